"""A designed transfer as JSON: `CraneDesign`, `save_design`, `load_design`."""

import dataclasses
import json
import math
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._models import AbstractCraneModel, FourBar
from .._params import CraneParams
from .._profiles import PiecewiseConstantAcceleration
from .._shapers import HoistPlan, TrolleyLimits
from .._simulate import simulate
from .robust import MultiPulseDesign
from .samples import residual_after_stop
from .two_step import TwoStepDesign

_FORMAT = "jaxshape.crane.design/1"


class CraneDesign(eqx.Module):
    """A designed transfer that can be saved, loaded and simulated: the crane, the trolley
    command (acceleration profile [m/s^2]), the hoist plan, the drive limits, the distance
    [m] and the trolley start [s]; ``design`` holds the design variables when there are any
    (`TwoStepDesign` or `MultiPulseDesign`) and ``info`` what the designer recorded (method,
    criterion, residuals). `save_design` / `load_design` write and read it as JSON;
    ``jaxshape design crane --load FILE`` simulates it."""

    params: CraneParams
    trolley: PiecewiseConstantAcceleration
    hoist: HoistPlan
    limits: TrolleyLimits
    distance: float = eqx.field(static=True)
    start: float = eqx.field(static=True)
    design: eqx.Module | None = None
    info: dict = eqx.field(static=True, default_factory=dict)

    @property
    def move_time(self) -> float:
        """Trolley start to stop [s]."""
        return float(self.trolley.switch_times[-1]) - self.start

    def simulate(self, t_after=20.0, n=1200, *, model: AbstractCraneModel = FourBar(), **kw):  # noqa: B008
        """The simulation (`simulate`) of ``model`` (default the four-bar `FourBar`) from
        t = 0 to ``t_after`` [s] after the stop on ``n`` times; keyword arguments go to
        `simulate`."""
        t_end = float(self.trolley.switch_times[-1]) + t_after
        kw = dict(saveat=jnp.linspace(0.0, t_end, n), rtol=1e-9, atol=1e-9) | kw
        return simulate(model, self.params, self.trolley, self.hoist.profile,
                        (0.0, t_end), **kw)

    def residuals(self, samples=None, **kw):
        """`residual_after_stop` of this command: (r (N,) [m], t_stop [s])."""
        return residual_after_stop(self.params, self.trolley, self.hoist, samples, **kw)


def _num(x):
    v = float(x)
    return None if math.isinf(v) else v


def _profile_json(prof):
    return dict(switch_times=np.asarray(prof.switch_times).tolist(),
                levels=np.asarray(prof.levels).tolist(),
                initial_position=float(prof.initial_position),
                initial_velocity=float(prof.initial_velocity),
                start_time=float(prof.start_time))


def save_design(path, design: CraneDesign) -> Path:
    """Write ``design`` (a `CraneDesign`) as JSON to ``path``; `load_design` reads it."""
    params = {f.name: _num(getattr(design.params, f.name))
              for f in dataclasses.fields(design.params)}
    d = design.design
    dv = None
    if d is not None:
        dv = dict(kind=type(d).__name__,
                  fields={k: (None if v is None else np.asarray(v).tolist())
                          for k, v in ((f.name, getattr(d, f.name))
                                       for f in dataclasses.fields(d))})
    doc = dict(format=_FORMAT, params=params, distance=design.distance, start=design.start,
               limits=dict(max_acceleration=float(design.limits.max_acceleration),
                           max_velocity=float(design.limits.max_velocity),
                           inversion_delay=float(design.limits.inversion_delay)),
               trolley=_profile_json(design.trolley),
               hoist=_profile_json(design.hoist.profile), design=dv, info=design.info)
    path = Path(path)
    path.write_text(json.dumps(doc, indent=2, default=float))
    return path


def load_design(path) -> CraneDesign:
    """Read a design saved by `save_design` (or ``jaxshape design crane --save``); returns
    a `CraneDesign` (``.simulate()``, ``.residuals(samples)``, ``.trolley`` for `simulate`).
    Raises ValueError naming the file and the field when it is not such a file."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"load_design: cannot read {str(path)!r}: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != _FORMAT:
        raise ValueError(f"load_design: {str(path)!r} is not a saved crane design (format "
                         f"{doc.get('format') if isinstance(doc, dict) else None!r}, expected "
                         f"{_FORMAT!r})")
    try:
        params = CraneParams(**{k: (math.inf if v is None else v)
                                for k, v in doc["params"].items()})

        def prof(d):
            return PiecewiseConstantAcceleration(d["switch_times"], d["levels"],
                                                 d["initial_position"], d["initial_velocity"],
                                                 d["start_time"])

        dv = doc.get("design")
        design = None
        if dv is not None:
            cls = {"TwoStepDesign": TwoStepDesign,
                   "MultiPulseDesign": MultiPulseDesign}[dv["kind"]]
            f = {k: (None if v is None else jnp.asarray(v, float))
                 for k, v in dv["fields"].items()}
            design = cls(**f)
        return CraneDesign(params, prof(doc["trolley"]), HoistPlan(prof(doc["hoist"])),
                           TrolleyLimits(**doc["limits"]), float(doc["distance"]),
                           float(doc["start"]), design, dict(doc.get("info") or {}))
    except (KeyError, TypeError) as exc:
        raise ValueError(f"load_design: {str(path)!r}: missing or invalid field {exc}") \
            from None
