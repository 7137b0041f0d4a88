"""Batched evaluation of a pure function over a batch of inputs: the one entry point of
every parameter sweep in jaxshape (pull-in maps, stability charts, eigen sweeps,
robust-shaper samples, frequency-response grids).

``sweep(fn, batch)`` is `jax.vmap`. On top of it, with the same numbers to rounding:

- ``chunk=N``: the batch is processed N elements at a time, so memory stays bounded for
  sweeps larger than memory. Under tracing (inside a jitted function) this is
  `jax.lax.map(..., batch_size=N)`; called eagerly it is a Python loop over fixed-size
  chunks of ONE compiled function (the last chunk padded), which can show progress.
- ``mesh=Mesh(devices, ("batch",))``: the batch axis is sharded over the mesh's devices
  by `jax.jit` with `NamedSharding`s (GSPMD); each device computes its own shard. The
  same call runs multi-host after `jax.distributed.initialize()`, with a
  mesh over `jax.devices()` (all hosts' devices): every process passes the same full
  batch, each computes its shards, and the result is gathered on every process.
  No scheduler of our own: placement and execution are JAX's.
"""

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from .._progress import Progress, check_progress
from ._x64 import is_tracer


def _leading(batch) -> int:
    leaves = jax.tree_util.tree_leaves(batch)
    if not leaves:
        raise ValueError("sweep: batch has no arrays (a pytree of arrays sharing a leading "
                         "batch axis is expected)")
    shapes = [np.shape(x) for x in leaves]
    if any(len(s) == 0 for s in shapes):
        raise ValueError(f"sweep: every batch leaf needs a leading batch axis, got a scalar "
                         f"leaf (leaf shapes {shapes}; a Python list of numbers is a pytree "
                         "of scalars: pass jnp.asarray(list))")
    sizes = {s[0] for s in shapes}
    if len(sizes) != 1:
        raise ValueError(f"sweep: batch leaves must share one leading axis, got sizes {sizes}")
    return sizes.pop()


def _check_options(fn, chunk, mesh, axis) -> None:
    """The concrete options of `sweep`: a clear error naming the argument."""
    if not callable(fn):
        raise TypeError(f"sweep: fn must be callable, got {type(fn).__name__}")
    if chunk is not None and (isinstance(chunk, (bool, np.bool_))
                              or not isinstance(chunk, (int, np.integer)) or chunk < 1):
        raise ValueError(f"sweep: chunk = {chunk!r} is invalid: must be None or an integer "
                         ">= 1 (elements per chunk)")
    if mesh is not None and not isinstance(mesh, Mesh):
        raise TypeError(f"sweep: mesh must be a jax.sharding.Mesh (e.g. "
                        f"numerics.batch_mesh()) or None, got {type(mesh).__name__}")
    if axis is not None:
        if mesh is None:
            raise ValueError(f"sweep: axis = {axis!r} needs a mesh (axis names a mesh axis)")
        if axis not in mesh.axis_names:
            raise ValueError(f"sweep: axis = {axis!r} is not an axis of the mesh "
                             f"{tuple(mesh.axis_names)}")


def _pad(batch, multiple: int):
    n = _leading(batch)
    pad = (-n) % multiple
    if pad == 0:
        return batch, n
    # Pad with copies of the first element: a valid input, so padded lanes cannot fail.
    return jax.tree_util.tree_map(
        lambda x: jnp.concatenate([jnp.asarray(x), jnp.repeat(jnp.asarray(x)[:1], pad, 0)]),
        batch), n


def _unpad(out, n):
    return jax.tree_util.tree_map(lambda x: x[:n], out)


_COMPILED: dict = {}


def _two_arg(fn, has_args: bool):
    return fn if has_args else (lambda b, _: fn(b))


def _vmapped(fn, has_args: bool):
    # fn(element, args): the batch is mapped, args (parameters) are broadcast.
    return jax.vmap(_two_arg(fn, has_args), in_axes=(0, None))


def _sharded_fn(fn, has_args: bool, mesh: Mesh, axis: str):
    # jit with shardings (GSPMD) rather than shard_map: lineax/optimistix solves inside
    # shard_map trip over varying-manual-axes types in their structure checks. GSPMD
    # partitions the vmapped batch axis; the batched while-loops of Newton solvers then
    # reduce their "any element still iterating" predicate across devices.
    key = (fn, has_args, mesh, axis)
    if key not in _COMPILED:
        _COMPILED[key] = jax.jit(
            _vmapped(fn, has_args),
            in_shardings=(NamedSharding(mesh, P(axis)), NamedSharding(mesh, P())),
            out_shardings=NamedSharding(mesh, P(axis)),
        )
    return _COMPILED[key]


def _place(batch, mesh: Mesh, axis: str):
    sharding = NamedSharding(mesh, P(axis))

    def put(x):
        x = np.asarray(x)
        # Works single- and multi-host: every process holds the full batch and
        # contributes the shards that live on its own devices.
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

    return jax.tree_util.tree_map(put, batch)


def _gather(out):
    if jax.process_count() > 1:  # covered by tests/test_multihost.py (two processes)
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(out, tiled=True)
    return out


def sweep(
    fn: Callable[..., Any],
    batch: Any,
    args: Any = None,
    *,
    chunk: int | None = None,
    mesh: Mesh | None = None,
    axis: str | None = None,
    progress: Callable[[int, int | None, str], Any] | bool | None = None,
) -> Any:
    """Evaluate ``fn`` on every element of ``batch`` (a pytree with a leading batch axis).

    **Arguments:**

    - `fn`: a pure function of one element (the pytree without its leading axis):
      ``fn(element)``, or ``fn(element, args)`` when `args` is given. Pass a module-level function so that the
      compiled sweep is reused across calls (the cache is keyed on ``fn``).
    - `batch`: pytree of arrays sharing their leading axis.
    - `args`: pytree broadcast to every element (parameters); replicated over a mesh.
    - `chunk`: process this many elements at a time (bounded memory): None or an
      integer >= 1 (a chunk larger than the batch is one chunk).
    - `mesh`: a `jax.sharding.Mesh`; the batch axis is sharded over its axis `axis`
      (default: the mesh's first axis name). Called eagerly, the batch is placed on the
      mesh and one sharded jit runs (chunk by chunk with `chunk`); called under `jax.jit`,
      sharding constraints on the batch and the outputs let GSPMD partition the traced
      sweep (a public sweep's jitted core passes its ``mesh`` here).
    - `progress`: the package's convention (`jaxshape._progress`): ``True`` shows a tqdm
      bar over the chunks, a callable gets ``(done, total, message)`` after each chunk
      (elements done, elements in all).

    **Returns:** the stacked outputs, identical (to rounding) whichever of plain, chunked
    or sharded evaluation is used.

    **Raises:** TypeError for a non-callable ``fn``, a ``mesh`` that is not a Mesh or a bad
    ``progress``; ValueError for a ``chunk`` that is not an integer >= 1, an ``axis``
    without a mesh or not in it, a batch without arrays, with a scalar leaf, or with
    leaves of different leading sizes.
    """
    check_progress(progress, "numerics.sweep")
    _check_options(fn, chunk, mesh, axis)
    traced = is_tracer(batch)
    has_args = args is not None
    _leading(batch)  # a clear error for ragged batches (static shapes: also when traced)
    if mesh is not None:
        axis = axis or mesh.axis_names[0]
        if traced or is_tracer(args):
            return _sharded_traced(fn, batch, args, has_args, mesh, axis, chunk)
        ndev = mesh.shape[axis]
        step = ndev * (chunk or 0) if chunk else None
        padded, n = _pad(batch, ndev if step is None else step)
        f = _sharded_fn(fn, has_args, mesh, axis)
        rep = jax.device_put(args, NamedSharding(mesh, P()))
        if step is None:
            return _unpad(_gather(f(_place(padded, mesh, axis), rep)), n)
        return _unpad(_chunks(lambda b: _gather(f(_place(b, mesh, axis), rep)), padded,
                              step, progress), n)
    if chunk is None:
        return _vmapped(fn, has_args)(batch, args)
    if traced or is_tracer(args):
        g = _two_arg(fn, has_args)
        return jax.lax.map(lambda b: g(b, args), batch, batch_size=chunk)
    padded, n = _pad(batch, chunk)
    key = (fn, has_args, "vmap")
    if key not in _COMPILED:
        _COMPILED[key] = jax.jit(_vmapped(fn, has_args))
    return _unpad(_chunks(lambda b: _COMPILED[key](b, args), padded, chunk, progress), n)


def _sharded_traced(fn, batch, args, has_args, mesh, axis, chunk):
    # Inside a jitted function (e.g. a public sweep's filter_jit core): sharding
    # constraints on the (padded) batch and on the outputs let GSPMD partition the
    # vmapped computation over the mesh; the surrounding jit is compiled for the mesh.
    ndev = mesh.shape[axis]
    spec = NamedSharding(mesh, P(axis))
    constrain = lambda t: jax.tree_util.tree_map(
        lambda x: jax.lax.with_sharding_constraint(x, spec), t)
    g = _vmapped(fn, has_args)
    step = ndev * chunk if chunk else None
    padded, n = _pad(batch, ndev if step is None else step)
    if step is None:
        return _replicate_multihost(_unpad(constrain(g(constrain(padded), args)), n), mesh)
    k = _leading(padded) // step
    stacked = jax.tree_util.tree_map(lambda x: x.reshape((k, step) + x.shape[1:]), padded)
    out = jax.lax.map(lambda b: constrain(g(constrain(b), args)), stacked)
    out = jax.tree_util.tree_map(lambda x: x.reshape((k * step,) + x.shape[2:]), out)
    return _replicate_multihost(_unpad(out, n), mesh)


def _replicate_multihost(out, mesh: Mesh):
    # With several processes a batch-sharded output of the surrounding jit would span
    # other hosts' devices, so no process could read it (np.asarray raises). As in the
    # eager path, every process gets the whole result: an all-gather inside the
    # computation (CPU: gloo collectives). One process: no constraint, nothing changes.
    if jax.process_count() == 1:
        return out
    rep = NamedSharding(mesh, P())
    return jax.tree_util.tree_map(lambda x: jax.lax.with_sharding_constraint(x, rep), out)


def _chunks(f, batch, step, progress):
    n = _leading(batch)
    outs = []
    with Progress(progress, total=n, desc="sweep", where="numerics.sweep") as bar:
        for start in range(0, n, step):
            part = jax.tree_util.tree_map(lambda x: x[start:start + step], batch)
            outs.append(jax.tree_util.tree_map(np.asarray, f(part)))
            bar.update(min(start + step, n) - bar.done)
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=0), *outs)


def batch_mesh(devices=None, axis: str = "batch") -> Mesh:
    """A one-dimensional mesh over ``devices`` (default: all devices of all hosts)."""
    if not isinstance(axis, str) or not axis:
        raise TypeError(f"batch_mesh: axis must be a non-empty string (the mesh axis name), "
                        f"got {axis!r}")
    devs = np.asarray(jax.devices() if devices is None else devices, dtype=object)
    if devs.size == 0:
        raise ValueError("batch_mesh: devices is empty (pass None for all devices, or a "
                         "list of jax devices)")
    if not all(isinstance(d, jax.Device) for d in devs.reshape(-1)):
        raise TypeError("batch_mesh: devices must be jax devices (e.g. jax.devices()), got "
                        f"{[type(d).__name__ for d in devs.reshape(-1)][:3]}")
    return Mesh(devs.reshape(-1), (axis,))
