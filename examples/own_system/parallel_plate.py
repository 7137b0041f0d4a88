"""Your own system: a parallel-plate actuator (spring k, mass m, damper c, gap g, area A,
no fringing) through jaxshape's generic actuator pipelines, each number against its
closed form. Run: python examples/own_system/parallel_plate.py
"""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np

from jaxshape import mirror

EPS0 = 8.854187817e-12  # F/m


class ParallelPlate(mirror.AbstractElectrostaticActuator):  # SI units; Q ~ 32
    k: float = 1.0; m: float = 1e-9; c: float = 1e-6  # N/m, kg, N s/m
    gap: float = 2e-6; area: float = 1e-8  # m, m^2

    def mass_matrix(self):
        return jnp.array([[self.m]])

    def damping_matrix(self):
        return jnp.array([[self.c]])

    def elastic_energy(self, x):
        return 0.5 * self.k * x[0] ** 2

    def capacitance(self, x):
        return EPS0 * self.area / (self.gap - x[0])


def run(plate=None, steps=12):
    """Each result beside its closed form, ``{name: (computed, reference)}``. ``steps``:
    L-BFGS steps of the gradient-optimized command (0 leaves that part out)."""
    plate = ParallelPlate() if plate is None else plate
    k, g, A, m = plate.k, plate.gap, plate.area, plate.m
    out = {}
    pin = mirror.actuator_pull_in(plate)
    vp = np.sqrt(8 * k * g**3 / (27 * EPS0 * A))
    out["pull_in_V"] = (float(pin.voltage), vp)
    out["pull_in_x"] = (float(pin.x[0]), g / 3)
    volts = jnp.array([0.0, 0.5, 0.9, 0.99]) * vp
    fr = mirror.actuator_frequencies(plate, volts)
    x = np.asarray(fr.x[:, 0])
    out["omega"] = (np.asarray(fr.omega[:, 0]),
                    np.sqrt((k - EPS0 * A * np.asarray(volts) ** 2 / (g - x) ** 3) / m))
    dyn = mirror.dynamic_pull_in(plate)
    out["dynamic_ratio"] = (float(dyn.ratio), np.sqrt(27 / 32))
    # Shaped move to half the STABLE travel (g/6; the plate cannot be held beyond g/3),
    # designed on the undamped plate: holding voltage from k x = eps A V^2 / (2 (g-x)^2)
    xt = g / 6
    vt = np.sqrt(2 * k * xt * (g - xt) ** 2 / (EPS0 * A))
    two = mirror.two_step_command(plate, vt, damped=False)
    v1 = np.sqrt(k * xt * g * (g - xt) / (EPS0 * A))
    out["two_step_V1"] = (float(two.command.levels[0]), v1)
    # switch time: t1 = int_0^xt dx / sqrt(-2 Pi(x) / m), x = xt (1 - cos u) / 2
    u, wq = np.polynomial.legendre.leggauss(40)
    u = 0.5 * np.pi * (u + 1)
    xq = 0.5 * xt * (1 - np.cos(u))
    pi = 0.5 * k * xq**2 - 0.5 * v1**2 * EPS0 * A * xq / (g * (g - xq))
    t1 = np.sum(0.5 * np.pi * wq * 0.5 * xt * np.sin(u) / np.sqrt(-2 * pi / m))
    out["two_step_t1"] = (float(two.command.switch_times[0]), t1)
    ts = jnp.linspace(0.0, 10 * t1, 2001)
    sim = mirror.simulate_actuator(plate, two.command, ts, damped=False)
    step = mirror.simulate_actuator(plate, mirror.VoltageCommand([vt, vt], [t1]), ts,
                                    damped=False)
    out["two_step_peak/target"] = (float(jnp.max(sim.x) / xt), 1.0)
    # a plain step overshoots to the turning point x(g - x) = eps A V^2 / (k g) of Pi = 0
    x_turn = 0.5 * g * (1 - np.sqrt(1 - 4 * EPS0 * A * vt**2 / (k * g**3)))
    out["step_peak/target"] = (float(jnp.max(step.x) / xt), x_turn / xt)
    if steps:
        # Gradient-optimized (optax L-BFGS through the DAMPED simulation) from a poor guess
        init = mirror.VoltageCommand([1.3 * vt, vt], [0.8 * t1])
        opt = mirror.optimize_actuator_command(plate, vt, init, steps=steps)
        e_move = 0.5 * k * xt**2
        out["optimized_residual/move_energy"] = (float(opt.residual_energy) / e_move, 0.0)
        damped = mirror.simulate_actuator(plate, opt.command, ts)
        out["optimized_peak/target"] = (float(jnp.max(damped.x) / xt), 1.0)
    grads = jax.grad(lambda p: mirror.actuator_pull_in(p).voltage)(plate)
    out["dVp_dk"] = (float(grads.k), vp / (2 * k))
    out["dVp_dgap"] = (float(grads.gap), 3 * vp / (2 * g))
    out["dVp_darea"] = (float(grads.area), -vp / (2 * A))
    return out


if __name__ == "__main__":
    import jaxshape

    jaxshape.enable_compilation_cache()
    for name, (got, ref) in run().items():
        err = np.max(np.abs(np.asarray(got) - ref)) / (np.max(np.abs(ref)) or 1.0)
        print(f"{name:28s} {np.array2string(np.asarray(got), precision=10):>40s}"
              f"  reference {np.array2string(np.asarray(ref), precision=10):>40s}"
              f"  {'rel.' if np.any(ref) else 'abs.'} diff {err:.2e}")
