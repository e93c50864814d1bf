"""``jaxcam validate``: planned gaits walked in MJX (:mod:`jaxcam.rollout`), batched.

Two inputs:

- a plan.npz (``jaxcam plan --out``): its 1 kHz whole-body motion on the
  physics grid, one rollout;
- a sweep folder (``jaxcam sweep --out``): ``n`` of its sweep-feasible gaits,
  spread over speed and always including each method's fastest, each planned
  again on the physics grid by every chosen method (the sweep's own
  settings), then rolled out in fixed-size batches (one compile for the batch
  shape). The results go to ``mjx_table.csv`` (merged into ``table.csv`` as the
  ``mjx_*`` columns; gaits not validated have them empty), ``mjx_summary.json``
  (per method: validated, passed, the pass fraction of the sweep-feasible
  gaits, measured CoP errors), ``mjx_agreement.json`` (per method the sweep's
  verdict against the MJX outcome, :data:`SUCCESS`: the confusion table's four
  counts and the agreement) and ``mjx_cop.png`` (measured against desired
  CoP for one gait, as the paper's Fig. 6).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxcam import gait, planner, rollout, validate

HOLD_SECONDS = 0.5  # the standing hold after each plan (falls after the last step count)


def plan_on_grid(model: planner.PlannerModel, p: gait.GaitParams, st: gait.GaitStructure, method: str,
                 settings: planner.PlannerSettings, max_iter: int, per_interval: int, times: jax.Array):
    """Algorithm 1 as the sweep plans it (its limits held at its ``per_interval``
    dense samples: the same plan) and the dense whole-body motion at ``times``
    (clipped to the plan's end)."""
    from jaxcam.sweep import plan_gaits

    cp, _ = plan_gaits(model, p, st, method, settings, max_iter, per_interval)
    m = validate.dense_motion(model, p, st, cp, jnp.minimum(times, cp.plan.t[-1]))
    ok = jnp.all(cp.dyn.ik_converged) & jnp.all(m.ik_converged)
    return {"qpos": m.qpos, "qvel": m.qvel, "qacc": m.qacc, "support": m.support, "cop_ref": m.cop_ref,
            "com_ref": m.com, "duration": cp.plan.t[-1], "ik_ok": ok}


def _cut(rm: rollout.RolloutModel, plan: dict, n_steps: int) -> rollout.Reference:
    """One planned gait (a dict of arrays on the grid) as a Reference of n_steps."""
    n = int(np.floor(float(plan["duration"]) / rm.dt + 1e-9)) + 1
    t = np.arange(n) * rm.dt
    return rollout.reference_from_motion(rm, t, *(np.asarray(plan[k])[:n] for k in rollout.MOTION_KEYS),
                                         n_steps=n_steps)


class Runner:
    """Batched rollouts of one robot with one batch shape (compiled once)."""

    def __init__(self, rm: rollout.RolloutModel, batch: int, n_steps: int,
                 settings: rollout.RolloutSettings | None = None):
        self.rm, self.batch, self.n_steps = rm, batch, n_steps
        self.settings = jax.tree_util.tree_map(jnp.asarray, settings or rollout.RolloutSettings())
        self.fn = rollout.batch_rollout_fn(rm)
        self.compiled = None
        self.compile_seconds = 0.0
        self.step_seconds = 0.0
        self.env_steps = 0

    def __call__(self, refs: list[rollout.Reference]):
        """Roll out ``refs`` (any number) in batches; returns (logs, metrics) per ref."""
        out_logs, out_met = [], []
        for i in range(0, len(refs), self.batch):
            chunk = refs[i: i + self.batch]
            padded = chunk + [chunk[-1]] * (self.batch - len(chunk))  # fixed shape
            stacked = rollout.stack_references(padded)
            if self.compiled is None:
                t0 = time.perf_counter()
                self.compiled = self.fn.lower(self.settings, stacked).compile()
                self.compile_seconds = time.perf_counter() - t0
            t0 = time.perf_counter()
            log, met = jax.device_get(jax.block_until_ready(self.compiled(self.settings, stacked)))
            self.step_seconds += time.perf_counter() - t0
            self.env_steps += self.batch * self.n_steps
            for j in range(len(chunk)):
                out_logs.append(jax.tree_util.tree_map(lambda a: a[j], log))
                out_met.append({k: np.asarray(v[j]).item() for k, v in met.items()})
        return out_logs, out_met

    @property
    def env_steps_per_second(self) -> float | None:
        return self.env_steps / self.step_seconds if self.step_seconds > 0 else None


def validate_gaits(robot, st: gait.GaitStructure, method: str, pb: gait.GaitParams,
                   settings: planner.PlannerSettings, max_iter: int, per_interval: int, dt: float = 0.002,
                   rollout_settings: rollout.RolloutSettings | None = None) -> list[dict]:
    """MJX rollouts of a batch of gaits ``pb`` (leading axis; ``settings``
    batched with them), each planned as the sweep plans it
    (:func:`plan_on_grid`): the rollout's metrics and ``mjx_success`` per
    gait (:func:`jaxcam.optimize` results off the sweep's grid)."""
    n = int(np.shape(pb.t_ss)[0])
    model = planner.planner_model(robot, structured=False)
    rm = rollout.rollout_model(robot.mj_model, robot.leg_dof_idx, dt=dt)
    durations = jax.vmap(lambda p: gait.waypoint_times(p, st)[-1])(pb)
    n_plan = int(np.floor(float(jnp.max(durations)) / dt + 1e-9)) + 1
    n_steps = n_plan + int(round(HOLD_SECONDS / dt))
    times = jnp.arange(n_plan) * dt
    planned = jax.device_get(jax.jit(jax.vmap(
        lambda p, s: plan_on_grid(model, p, st, method, s, max_iter, per_interval, times)))(pb, settings))
    runner = Runner(rm, n, n_steps, rollout_settings)
    return [r for r, _ in roll_out_planned(runner, rm, planned, n, n_steps)]


def roll_out_planned(runner: Runner, rm: rollout.RolloutModel, planned: dict, n: int, n_steps: int) -> list:
    """The first ``n`` plans of a batch of :func:`plan_on_grid` rolled out:
    per plan (metrics with ``plan_ik_ok`` and ``mjx_success``, and its
    (reference, log) or None). A plan that blew up is not rolled out."""
    one = [{k: v[j] for k, v in planned.items()} for j in range(n)]
    finite = [all(np.all(np.isfinite(p[k])) for k in ("qpos", "qvel", "qacc")) for p in one]
    go = [j for j in range(n) if finite[j]]
    refs = [_cut(rm, one[j], n_steps) for j in go]
    logs, met = runner(refs) if go else ([], [])
    out = []
    for j in range(n):
        r = {"plan_ik_ok": bool(planned["ik_ok"][j])}
        if finite[j]:
            k = go.index(j)
            r |= met[k]
            kept = (refs[k], logs[k])
        else:
            r |= {key: np.nan for key in rollout.METRIC_KEYS} | {"mjx_ok": False, "mjx_fell": False}
            kept = None
        r["mjx_success"] = mjx_success(r)
        out.append((r, kept))
    return out


# --- a single plan.npz ------------------------------------------------------------


def validate_plan_file(path: str | Path, dt: float = 0.002, settings: rollout.RolloutSettings | None = None,
                       out_dir: str | Path | None = None) -> dict:
    """Roll out one plan.npz; returns the metrics (and writes mjx_cop.png to ``out_dir``)."""
    import mujoco

    plan = dict(np.load(path))
    m = mujoco.MjModel.from_xml_string(str(plan["model_xml"]))
    rm = rollout.rollout_model(m, plan["leg_dofs"], dt=dt)
    n = rollout.grid_samples(rm, plan["t"]).shape[0] + int(round(HOLD_SECONDS / dt))
    ref = rollout.reference_from_plan(rm, plan, n)
    run = Runner(rm, 1, n, settings)
    logs, met = run([ref])
    method = json.loads(str(plan["metrics_json"])).get("method", "plan") if "metrics_json" in plan else "plan"
    res = met[0] | {"method": method, "env_steps_per_second": run.env_steps_per_second,
                    "compile_seconds": run.compile_seconds, "dt": dt}
    if out_dir is not None:
        from jaxcam.plots import plot_mjx_cop

        res["figures"] = [str(p) for p in plot_mjx_cop({method: (ref, logs[0])}, dt, Path(out_dir), Path(path).stem)]
    return res


# --- a sweep folder ------------------------------------------------------------------


def choose_gaits(rows: list[dict], methods: tuple[str, ...], n: int) -> list[int]:
    """``n`` gait indices among the sweep-feasible ones (of any method), spread
    evenly over speed, always including each method's fastest feasible gait."""
    feas = [r for r in rows if r["feasible"] and r["method"] in methods]
    if not feas:
        return []
    speed = {}
    for r in feas:
        speed[r["gait_index"]] = r["speed"]
    must = []
    for m in methods:
        mine = [r for r in feas if r["method"] == m]
        if mine:
            must.append(max(mine, key=lambda r: (r["speed"], -r["gait_index"]))["gait_index"])
    order = sorted(speed, key=lambda g: (speed[g], g))
    picks = list(dict.fromkeys(must))
    if n > len(picks):
        rest = [g for g in order if g not in picks]
        k = min(n - len(picks), len(rest))
        picks += [rest[int(i)] for i in np.unique(np.round(np.linspace(0, len(rest) - 1, k)).astype(int))]
    return sorted(picks, key=lambda g: (speed[g], g))


MJX_TABLE = "mjx_table.csv"
AGREEMENT = "mjx_agreement.json"
SUCCESS = {"foothold_err_max": 0.02, "torque_sat_longest": 0.02, "slip_max": 0.01}
"""What a rollout must meet to count as executed: it stands through the whole gait,
each stance sole within 2 cm of its planned foothold, no motor at its torque limit
for more than 20 ms, no loaded sole slipping more than 1 cm."""


def mjx_missed(r: dict) -> list[str]:
    """What one rollout's metrics missed of :data:`SUCCESS`: ``["fell"]`` or
    ``["no rollout"]`` where it did not run through, else the names of the
    criteria over their limit (a NaN misses); empty where it passed."""
    if not bool(r["mjx_ok"]):
        return ["fell" if r.get("mjx_fell") else "no rollout"]
    return [k for k, v in SUCCESS.items() if not float(r[f"mjx_{k}"]) <= v]


def mjx_success(r: dict) -> bool:
    """The MJX outcome of one rollout's metrics (:data:`SUCCESS`)."""
    return not mjx_missed(r)


def agreement(results: list[dict], methods: tuple[str, ...]) -> dict:
    """Per method: the sweep's verdict against the MJX outcome over the validated
    gaits (the four counts of the confusion table) and the fraction that agree."""
    out = {}
    for m in methods:
        mine = [r for r in results if r["method"] == m]
        c = {f"{'feasible' if f else 'infeasible'}_{'success' if ok else 'failure'}":
             sum(1 for r in mine if bool(r["sweep_feasible"]) == f and bool(r["mjx_success"]) == ok)
             for f in (True, False) for ok in (True, False)}
        agree = c["feasible_success"] + c["infeasible_failure"]
        out[m] = c | {"validated": len(mine), "agreement": agree / len(mine) if mine else None}
    return {"criteria": SUCCESS, "per_method": out}


def format_agreement(a: dict) -> str:
    """The confusion tables as text (jaxcam validate prints them)."""
    lines = []
    for m, c in a["per_method"].items():
        frac = "n/a" if c["agreement"] is None else f"{100 * c['agreement']:.1f} %"
        lines += [f"{m}: sweep verdict against MJX outcome ({c['validated']} gaits, agreement {frac})",
                  f"  {'':>18} {'MJX success':>12} {'MJX failure':>12}",
                  f"  {'sweep feasible':>18} {c['feasible_success']:>12} {c['feasible_failure']:>12}",
                  f"  {'sweep infeasible':>18} {c['infeasible_success']:>12} {c['infeasible_failure']:>12}"]
    return "\n".join(lines)


def validate_sweep(folder: str | Path, n: int = 16, methods: tuple[str, ...] | None = None, batch: int = 16,
                   dt: float = 0.002, settings: rollout.RolloutSettings | None = None, progress: bool = True,
                   plot_gait: int | None = None) -> dict:
    """Validate ``n`` gaits of a sweep folder in MJX with each method (see the module docstring)."""
    from jaxcam import sweep
    from jaxcam.robot import load_robot

    folder = Path(folder)
    summary = json.loads((folder / "summary.json").read_text())
    sweep_file = Path(summary["sweep_file"])
    if not sweep_file.is_file():
        raise FileNotFoundError(f"{folder}/summary.json names the sweep file {sweep_file}, which is not there "
                                "(run jaxcam validate from where the sweep ran)")
    cfg = sweep.load_sweep(sweep_file)
    manifest = json.loads((folder / "manifest.json").read_text())
    if manifest.get("digest") != cfg.digest():
        raise ValueError(f"{sweep_file} changed since {folder} was computed (config digest differs)")
    methods = tuple(cfg.methods if methods is None else methods)
    for m in methods:
        if m not in cfg.methods:
            raise ValueError(f"--method: {m!r} not in the sweep's methods {list(cfg.methods)}")
    rows = sweep.read_table(folder / "table.csv")
    gaits = choose_gaits(rows, methods, n)
    if plot_gait is not None:
        if not 0 <= plot_gait < len(cfg.rows):
            raise ValueError(f"--plot-gait: {plot_gait} not a gait_index of {folder} (0..{len(cfg.rows) - 1})")
        gaits = sorted(set(gaits) | {plot_gait})
    if not gaits:
        raise ValueError(f"{folder}: no sweep-feasible gait to validate")
    feasible = {(r["gait_index"], r["method"]): bool(r["feasible"]) for r in rows}

    robot = load_robot(cfg.robot)
    model = planner.planner_model(robot, structured=False, upper_body=cfg.upper_body)  # batches of ~16: latency-bound
    rm = rollout.rollout_model(robot.mj_model, robot.leg_dof_idx, dt=dt)
    st, _, gcfg = gait.load_gait(cfg.gait)
    base = dict(gcfg.get("params", {}) or {})
    _, _, pset, _ = sweep._inputs(cfg)  # the sweep's planner settings
    params = [gait.make_params(st, **(base | cfg.rows[g])) for g in gaits]
    durations = [float(gait.waypoint_times(p, st)[-1]) for p in params]
    n_plan = int(np.floor(max(durations) / dt + 1e-9)) + 1
    n_steps = n_plan + int(round(HOLD_SECONDS / dt))
    times = jnp.arange(n_plan) * dt

    t_start = time.perf_counter()
    runner = Runner(rm, batch, n_steps, settings)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(gaits) * len(methods), unit="rollout", dynamic_ncols=True, desc="mjx validate")
    results, kept, plan_s = [], {}, 0.0
    for method in methods:
        fn = jax.jit(jax.vmap(lambda p, s, _m=method: plan_on_grid(model, p, st, _m, s, cfg.max_iter,
                                                                   cfg.per_interval, times),
                              in_axes=(0, None)))
        for i in range(0, len(gaits), batch):
            idx = list(range(i, min(i + batch, len(gaits))))
            rows_b = [cfg.rows[gaits[j]] for j in idx]
            pb = sweep.gait_batch(st, base, rows_b + [rows_b[-1]] * (batch - len(idx)))  # fixed shape
            t0 = time.perf_counter()
            planned = jax.device_get(fn(pb, pset))
            plan_s += time.perf_counter() - t0
            for gi, (r, k) in zip(idx, roll_out_planned(runner, rm, planned, len(idx), n_steps)):
                g = gaits[gi]
                results.append({"gait_index": g, "method": method, "sweep_feasible": feasible.get((g, method), False)}
                               | r)
                if k is not None:
                    kept[(g, method)] = k
            _write_table(folder, results, methods)  # after every batch: an interrupted run keeps what it did
            if bar is not None:
                bar.update(len(idx))
    if bar is not None:
        bar.close()

    results.sort(key=lambda r: (r["gait_index"], methods.index(r["method"])))
    _write_table(folder, results, methods)
    sweep.merge_mjx_columns(folder)

    per = {}
    for m in methods:
        mine = [r for r in results if r["method"] == m]
        sf = [r for r in mine if r["sweep_feasible"]]
        ok = [r for r in sf if r["mjx_ok"]]
        per[m] = {
            "validated": len(mine), "sweep_feasible": len(sf), "mjx_passed": len(ok),
            "mjx_pass_fraction_of_sweep_feasible": len(ok) / len(sf) if sf else None,
            "mjx_cop_err_mean_x": float(np.mean([r["mjx_cop_err_mean_x"] for r in ok])) if ok else None,
            "mjx_cop_err_mean_y": float(np.mean([r["mjx_cop_err_mean_y"] for r in ok])) if ok else None,
            "plan_cop_err_mean_x": _mean_plan(rows, m, [r["gait_index"] for r in ok], "cop_err_mean_x"),
            "plan_cop_err_mean_y": _mean_plan(rows, m, [r["gait_index"] for r in ok], "cop_err_mean_y"),
        }
    # the paired comparison: gaits every method planned feasibly and walked in MJX
    by = {(r["gait_index"], r["method"]): r for r in results}
    paired = [g for g in gaits if all(by[(g, m)]["sweep_feasible"] and by[(g, m)]["mjx_ok"] for m in methods)]
    paired_err = {"gaits": paired} | {
        f"{m}_mjx_cop_err_mean_{a}": float(np.mean([by[(g, m)][f"mjx_cop_err_mean_{a}"] for g in paired]))
        if paired else None for m in methods for a in "xy"}
    both = [g for g in gaits if all((g, m) in kept for m in methods)]
    if plot_gait is None and both:
        frontier = (summary.get("max_feasible_gait") or {}).get("baseline") or {}
        plot_gait = frontier["gait_index"] if frontier.get("gait_index") in both else both[-1]
    from jaxcam.plots import plot_mjx_cop

    figs = []
    if all((plot_gait, m) in kept for m in methods):
        figs = plot_mjx_cop({m: kept[(plot_gait, m)] for m in methods}, dt, folder, "mjx_cop",
                            title=f"gait {plot_gait}: {_describe(cfg, plot_gait)}")
    out = {
        "gaits": gaits, "methods": list(methods), "per_method": per, "paired": paired_err,
        "dt": dt, "batch": batch, "n_steps": n_steps,
        "env_steps_per_second": runner.env_steps_per_second, "compile_seconds_rollout": runner.compile_seconds,
        "plan_seconds_with_compile": plan_s, "wall_seconds": time.perf_counter() - t_start, "plot_gait": plot_gait,
        "figures": [str(p) for p in figs],
        "controller": dict(zip(rollout.RolloutSettings._fields, map(float, runner.settings))),
    }
    out["agreement"] = agreement(results, methods)
    (folder / AGREEMENT).write_text(json.dumps(out["agreement"], indent=2))
    (folder / "mjx_summary.json").write_text(json.dumps(out, indent=2))
    return out


def _write_table(folder: Path, results: list[dict], methods: tuple[str, ...]) -> None:
    from jaxcam import sweep

    cols = ["gait_index", "method", "sweep_feasible", "plan_ik_ok", *rollout.METRIC_KEYS, "mjx_success"]
    rows = sorted(results, key=lambda r: (r["gait_index"], methods.index(r["method"])))
    sweep._write_atomic(folder / MJX_TABLE, sweep._rows_text(cols, rows))


def _mean_plan(rows, method, gaits, key):
    v = [r[key] for r in rows if r["method"] == method and r["gait_index"] in set(gaits)]
    return float(np.mean(v)) if v else None


def _describe(cfg, g: int) -> str:
    r = cfg.rows[g]
    return ", ".join(f"{k} {float(np.mean(np.asarray(v, float))):.3g}" for k, v in r.items())
