"""Your own system: an overhead crane with a hook (mass m1 on the hoisted cable L) and a
payload (m2 on rigging l2), a double pendulum with two sway modes, through jaxshape's crane
tools. Run: python examples/own_system/hook_payload.py [--quick]"""
import sys

import jax

jax.config.update("jax_enable_x64", True)
import equinox as eqx
import jax.numpy as jnp
import optax

from jaxshape import crane, numerics


class HookPayload(crane.AbstractCraneModel):  # y = (theta1, theta2, rates) [rad, rad/s]
    state_size = 4
    m1: jax.Array = eqx.field(converter=jnp.asarray, default=1000.0)  # hook [kg]
    m2: jax.Array = eqx.field(converter=jnp.asarray, default=2000.0)  # payload [kg]
    l2: jax.Array = eqx.field(converter=jnp.asarray, default=4.0)  # rigging [m]

    def rhs(self, y, acc, L, Ld, Ldd, p):  # both masses' tangential Newton equations
        s1, c1, s2, c2 = jnp.sin(y[0]), jnp.cos(y[0]), jnp.sin(y[1]), jnp.cos(y[1])
        sd, cd, M, g = jnp.sin(y[0] - y[1]), jnp.cos(y[0] - y[1]), self.m1 + self.m2, p.gravity
        b1 = -M * (g * s1 + acc * c1 + 2 * Ld * y[2]) - self.m2 * self.l2 * y[3] ** 2 * sd
        b2 = -g * s2 - acc * c2 - Ldd * sd - 2 * Ld * y[2] * cd + L * y[2] ** 2 * sd
        det = (M - self.m2 * cd**2) * L * self.l2
        return jnp.stack([y[2], y[3], self.l2 * (b1 - self.m2 * cd * b2) / det,
                          L * (M * b2 - cd * b1) / det])

    def payload_position(self, y, L, p):
        return jnp.stack([L * jnp.sin(y[0]) + self.l2 * jnp.sin(y[1]),
                          L * jnp.cos(y[0]) + self.l2 * jnp.cos(y[1])])

    def sway(self, y, L, p):  # the payload's angle seen from the trolley [rad]
        return jnp.arctan2(*self.payload_position(y, L, p))

    def sway_rate(self, y, L, Ld, p):
        dy = jnp.concatenate([y[2:], 0 * y[2:]])
        return jax.jvp(lambda q, l: self.sway(q, l, p), (y, L), (dy, Ld))[1]

    def constraint_residual(self, y, L, p):  # no closure constraint
        return jnp.zeros(2)

    def energy(self, y, L, p):
        r, v = jax.jvp(lambda q: self.payload_position(q, L, p), (y,),
                       (jnp.concatenate([y[2:], 0 * y[2:]]),))
        return (0.5 * self.m1 * (L * y[2]) ** 2 + 0.5 * self.m2 * v @ v
                - p.gravity * (self.m1 * L * jnp.cos(y[0]) + self.m2 * r[1]))

    def initial_state(self, p, L, Ldot=0.0, sway=0.0, sway_rate=0.0):
        return jnp.stack([sway, sway, sway_rate, sway_rate]) * jnp.ones(4)


P, S = crane.CraneParams.full_scale(), 20.0  # 3 m/s, 0.5 m/s^2 trolley; 20 m transfer
LIM, HOIST = crane.TrolleyLimits.of(P), crane.HoistPlan.move(P, 12.0, 7.0)  # hoist 12 -> 7 m


@jax.jit
def modes(model, L):  # linear sway frequencies [rad/s]: eigenvalues of d rhs / dy at rest
    J = jax.jacfwd(lambda y: model.rhs(y, 0.0, L, 0.0, 0.0, P))(jnp.zeros(4))
    return jnp.sort(jnp.abs(jnp.linalg.eigvals(J).imag))[::2]


def closed_form(model, L):  # det(K - w^2 M) = 0: (1-mu) L l2 w^4 - g (L+l2) w^2 + g^2 = 0
    mu, l2, g = model.m2 / (model.m1 + model.m2), model.l2, P.gravity  # (the slow root in
    q = L + l2 + jnp.sqrt((L + l2) ** 2 - 4 * (1 - mu) * L * l2)  # Vieta's form: no cancellation)
    return jnp.sqrt(jnp.stack([2 * g / q, g * q / (2 * (1 - mu) * L * l2)]))


def residual(trolley, model, n=64):  # payload offset from the trolley after the stop [m]
    stop = trolley.switch_times[-1]
    ts = stop + jnp.linspace(0.0, 2 * 2 * jnp.pi / closed_form(model, 7.0)[0], n)
    return crane.simulate(model, P, trolley, HOIST.profile, (0.0, ts[-1]), saveat=ts,
                          rtol=1e-8, atol=1e-8).payload_offset[:, 0]


def command(x):  # 4 equal impulses per rigid-body phase, delays x (6,) [s]; same distance
    bt, bj = crane.rigid_body_command(S, LIM)
    ta, td = (jnp.concatenate([jnp.zeros(1), jnp.abs(d)]) for d in (x[:3], x[3:]))
    t = jnp.concatenate([(bt[:2, None] + ta).ravel(),
                         (bt[2:, None] + td + ta.mean() - td.mean()).ravel()])
    k = jnp.argsort(t)
    return crane.PiecewiseConstantAcceleration(t[k], jnp.cumsum(jnp.repeat(bj, 4)[k]) / 4)


def loss(x, models):  # mean square residual [cm^2] over a batch of models (vmap)
    return 1e4 * jnp.mean(jax.vmap(lambda m: residual(command(x), m))(models) ** 2)


def run(quick=False):
    model, w = HookPayload(), closed_form(HookPayload(), 7.0)  # shapers for the final L
    shape = lambda s, om: crane.Convolved(s, omega=om).command(P, S, HOIST, LIM).trolley
    two = lambda s: crane.convolve(s, s, ratios=(1.0, float(w[1] / w[0])))
    bt, bj = crane.rigid_body_command(S, LIM)
    c = {"unshaped": crane.PiecewiseConstantAcceleration(bt, jnp.cumsum(bj)),
         "ZV (mode 1)": shape(crane.ZV(), w[0]),
         "ZV*ZV": shape(two(crane.ZV()), w[0]), "ZVD*ZVD": shape(two(crane.ZVD()), w[0])}
    x0 = jnp.tile(two(crane.ZV()).impulses(w[0])[1][1:], 2)  # start: the convolved ZV
    one = jax.tree_util.tree_map(lambda a: a[None], model)
    m2, l2 = jnp.meshgrid(jnp.array([1500.0, 2500.0]), jnp.array([3.5, 4.5]))
    batch = HookPayload(1000.0 + 0 * m2.ravel(), m2.ravel(), l2.ravel())
    steps = 10 if quick else 40
    adam = optax.adam(optax.cosine_decay_schedule(0.1, steps, 0.05))
    for name, models in (("optimized", one), ("robust", batch)):
        c[name] = command(numerics.optimize(loss, x0, models, optimizer=adam,
                                            max_steps=steps).params)
    both = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), one, batch)

    def row(tr):  # residual [mm] nominal, worst over the batch; move time [s]
        r = 1e3 * jnp.max(jnp.abs(jax.vmap(lambda m: residual(tr, m))(both)), axis=1)
        return float(r[0]), float(jnp.max(r[1:])), float(tr.switch_times[-1])

    rows = {k: row(tr) for k, tr in c.items()}
    return {"rows": rows, "x0": x0, "batch": batch, "commands": c, "omega": w}


if __name__ == "__main__":
    for L in (12.0, 9.5, 7.0):
        m, ref = modes(HookPayload(), L), closed_form(HookPayload(), L)
        print(f"L = {L:4.1f} m: linear modes {m} rad/s, closed form {ref}, max rel. "
              f"difference {float(jnp.max(jnp.abs(m / ref - 1))):.1e}")
    print(f"{'shaper':<12} residual sway [mm]  worst over m2, l2 [mm]  move time [s]")
    for k, (r, rw, t) in run("--quick" in sys.argv)["rows"].items():
        print(f"{k:<12} {r:18.1f}  {rw:22.1f}  {t:13.2f}")
