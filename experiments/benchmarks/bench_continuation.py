"""Benchmark: Algorithm 1 from a neighbour's converged state against a cold start.

    python experiments/benchmarks/bench_continuation.py [--no-polish]

The planner test's gait (tests/test_planner.py: 2 steps, 0.3 m in 0.7 s, a
30 rad/s^2 acceleration limit) is planned cold; three gaits up to 1 cm and
10 ms away are then planned cold, from its full converged state (offsets,
swing relative to each gait's own default, swing-QP iterates:
``PlanStart.relative(...).at(...)``) and from its offsets alone. Printed per
start: Algorithm 1's iterations, its changes, and how far the offsets and the
swing end from the cold plan's. ``--no-polish`` leaves the swing QPs at
ADMM's iterates (the planner polishes them, swing_qp.SWING_SOLVER): the
comparison that shows why.
"""

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxcam  # noqa: E402
from jaxcam import gait, planner, swing_qp  # noqa: E402
from jaxcam.solvers import ADMM  # noqa: E402

if "--no-polish" in sys.argv:
    d = list(swing_qp.solve_swing_qp.__defaults__)
    d[-1] = ADMM(check_every=5, scaling_sweeps=5, polish=False)
    swing_qp.solve_swing_qp.__defaults__ = tuple(d)

ST = gait.GaitStructure(n_steps=2, n_ss=12, n_ds=4, n_settle=6)
model = planner.planner_model(jaxcam.load_robot("talos"))
model = model._replace(qdd_max=jnp.full_like(model.qdd_max, 30.0))


def params(L, T):
    return gait.make_params(ST, step_length=L, t_ss=T, t_ds=0.2, t_settle=0.6, com_height=0.82)


run = jax.jit(lambda p, start: planner.plan_cam(model, p, ST, method="cam", max_iter=10, start=start))
cold = lambda p: planner.PlanStart.cold(model, p, ST)  # noqa: E731


def show(name, r):
    d = np.asarray(r.delta)[: int(r.iterations)]
    print(f"{name:<28} iterations {int(r.iterations):2d} converged {bool(r.converged)!s:5}  changes "
          + " ".join(f"{v:.1e}" for v in d))


p = params(0.3, 0.7)
t0 = time.perf_counter()
base = run(p, cold(p))
print(f"compile + first plan {time.perf_counter() - t0:.0f} s; swing QPs polished: {'--no-polish' not in sys.argv}")
show("0.300 m 0.700 s cold", base)
for L, T in [(0.31, 0.71), (0.305, 0.705), (0.3055, 0.708)]:
    q = params(L, T)
    c = run(q, cold(q))
    w = run(q, planner.PlanStart.of(base).relative(p, ST).at(q, ST))
    o = run(q, cold(q)._replace(delta_e_xy=base.delta_e_xy))
    show(f"{L:.4f} m {T:.3f} s cold", c)
    for name, x in (("from neighbour", w), ("from neighbour's offsets", o)):
        show(f"  {name}", x)
        print(f"{'':<30}offsets {float(jnp.max(jnp.abs(x.delta_e_xy - c.delta_e_xy))):.1e} m, "
              f"swing {1e3 * float(jnp.max(jnp.abs(x.W - c.W))):.2f} mm from the cold plan")
