"""Gait sweeps on a tiny grid: resume, reason codes, no NaN leaks, the table's columns."""

import json
import math

import numpy as np
import pytest
import yaml

from jaxcam import cli, gait
from jaxcam.solvers.ik import IKSettings
from jaxcam.sweep import REASONS, RESULT_COLUMNS, SweepConfigError, load_sweep, param_columns, read_table, run_sweep, table_columns
from tiny_sweep import POINTS, write_sweep

NON_RESULT = {"seconds_per_gait"}
_write = write_sweep


def _results(rows):
    """The rows without the timing columns, NaN made comparable (an unreachable
    gait's own margins are NaN)."""
    nan = lambda v: "nan" if isinstance(v, float) and math.isnan(v) else v  # noqa: E731
    return [{k: nan(v) for k, v in r.items() if k not in NON_RESULT} for r in rows]


def test_resumed_sweep_gives_the_same_table(straight):
    tmp, cfg, _, rows = straight
    out = tmp / "resumed"
    first = run_sweep(cfg, out, progress=False, max_chunks=1)  # interrupted after one chunk
    assert not first["complete"] and first["n_rows"] == 2 * len(cfg.methods)
    part0 = (out / "parts" / "part_00000_baseline.csv").read_text()
    run_sweep(cfg, out, resume=True, progress=False)
    assert (out / "parts" / "part_00000_baseline.csv").read_text() == part0  # skipped, not recomputed
    assert _results(read_table(out / "table.csv")) == _results(rows)
    other = load_sweep(_write(tmp, "other", cop_margin=0.02))
    with pytest.raises(SweepConfigError, match="different sweep"):
        run_sweep(other, out, resume=True, progress=False)
    # the same gait structure from another file (another folder, another text) is the
    # same executable: the fixture's, not a compile (a stored one is keyed alike)
    moved = tmp / "moved"
    moved.mkdir()
    moved_cfg = _write(moved, "moved")
    gait_file = moved / "tiny_gait.yaml"
    gait_file.write_text("# the tiny gait, moved\n" + gait_file.read_text())
    again = run_sweep(load_sweep(moved_cfg), moved / "out", progress=False, max_chunks=1)
    assert again["compile_seconds"] == 0.0


@pytest.mark.slow  # ~50 s: two processes start and compile (the pinning itself: tests/test_workers.py)
def test_worker_processes_write_the_same_table(straight):
    """Two spawned workers, one per core, each computing whole chunks: the same results, bit for bit
    (the baseline alone, the cheapest evaluator to compile, once in each worker)."""
    tmp, cfg, _, rows = straight
    one = load_sweep(_write(tmp, "baseline_only", methods=["baseline"]))
    out = tmp / "workers"
    summary = run_sweep(one, out, progress=False, workers=2)
    assert summary["workers"] == 2 and summary["complete"]
    assert _results(read_table(out / "table.csv")) == _results([r for r in rows if r["method"] == "baseline"])
    with pytest.raises(ValueError, match="workers = -1"):
        run_sweep(one, tmp / "bad", progress=False, workers=-1)


def test_reason_codes_and_no_nan_leak(straight):
    tmp, cfg, summary, rows = straight
    by = {(r["gait_index"], r["method"]): r for r in rows}
    for m in cfg.methods:
        assert by[(1, m)]["reason"] == "ik_unreachable" and not by[(1, m)]["feasible"]
        # the same gait beside the unreachable one and beside a good one: the same numbers
        a, b = by[(0, m)], by[(2, m)]
        for k in table_columns(cfg):
            if k in NON_RESULT | {"gait_index"}:
                continue
            if isinstance(a[k], float):
                assert math.isfinite(a[k]), k
                assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-12), k
            else:
                assert a[k] == b[k], k
        assert a["feasible"] and a["reason"] == "feasible"
    assert summary["reason_counts"]["baseline"]["ik_unreachable"] == 1
    # the unreachable gait leaves Algorithm 1's loop at its first iteration (its QPs get no
    # iterations), so it holds no one in its chunk; it is not reported converged
    assert by[(1, "cam")]["iterations"] == 1 and not by[(1, "cam")]["converged"]
    for m in cfg.methods:  # its IK failed somewhere: the worst residual says so (a diverged sample's is inf)
        assert by[(1, m)]["ik_residual_max"] > IKSettings().tol, by[(1, m)]
    assert summary["max_feasible_speed"]["baseline"] == pytest.approx(0.25)

    # a velocity limit far below what walking needs: every reachable gait fails on it;
    # so with effort limits lowered below the torques walking needs, and with a
    # friction coefficient below the force ratio it needs (no recompile: traced limits)
    for name, limits, reason in [("low", {"qd_scale": 0.1}, "joint_velocity_limit"),
                                 ("weak", {"tau_scale": 0.05}, "joint_torque_limit"),
                                 ("icy", {"mu_scale": 0.02}, "contact_force")]:
        low = load_sweep(_write(tmp, name, limits=limits))
        run_sweep(low, tmp / name, progress=False)
        for r in read_table(tmp / name / "table.csv"):
            assert r["reason"] == ("ik_unreachable" if r["gait_index"] == 1 else reason), (name, r)
    # the limits held at every dense sample: with velocity limits the swing QP must
    # meet and no backoff, the QP's samples alone let the swing overshoot between
    # them; plan_within_limits tightens those bounds, so a gait whose QPs solved
    # meets the limits at all the sweep's dense samples
    # (at 0.27 x the velocity limits every reachable gait's QPs solve, and the 0.25 m step's
    # swing overshoots between the QP's samples until re-planned)
    tight = load_sweep(_write(tmp, "tight", limits={"qd_scale": 0.27, "limit_backoff": 1.0}))
    run_sweep(tight, tmp / "tight", progress=False)
    cam = [r for r in read_table(tmp / "tight" / "table.csv") if r["method"] == "cam" and r["gait_index"] != 1]
    assert any(r["limit_scale_min"] < 1.0 for r in cam), cam  # the re-plan acted
    for r in cam:
        if r["qp_status_max"] == 1:
            assert r["qdot_ratio_max"] <= 1.0 and r["qddot_ratio_max"] <= 1.0, r
    for r in rows:  # the default limits: the new margins in the table, finite for the unreachable gait too
        assert math.isfinite(r["torque_ratio_max"]) and math.isfinite(r["friction_ratio_max"]), r
        if r["gait_index"] != 1:
            assert 0.0 < r["torque_ratio_max"] < 1.0 and 0.0 < r["friction_ratio_max"] < 1.0, r


def test_table_columns_are_gait_keys_and_rows_replan(straight):
    tmp, cfg, summary, rows = straight
    header = (tmp / "straight" / "table.csv").read_text().splitlines()[0].split(",")
    assert header == table_columns(cfg)
    assert param_columns(cfg) == ["step_length", "t_ss", "t_ds"]
    assert all(k in gait.DEFAULTS for k in param_columns(cfg))
    assert {r["reason"] for r in rows} <= set(REASONS)
    assert len(rows) == len(POINTS) * len(cfg.methods)
    r = next(x for x in rows if x["gait_index"] == 3)
    _, p, _ = gait.load_gait(cfg.gait, {k: r[k] for k in param_columns(cfg)})  # `jaxcam plan GAIT --set ...`
    assert float(p.t_ss) + float(p.t_ds) == pytest.approx(1.0)
    assert float(p.t_ds) == pytest.approx(1.0 * 0.2 / 0.9)  # the gait file's double-support share
    assert r["speed"] == pytest.approx(0.25 / 1.0)
    s = json.loads((tmp / "straight" / "summary.json").read_text())
    assert set(s["max_feasible_speed"]) == {"baseline", "cam"} and s["complete"]
    assert s["gaits_per_second"] > 0 and s["gait_file"] == cfg.gait


def test_plot_redraws_from_the_folder(straight, capsys):
    tmp, _, _, _ = straight
    assert cli.main(["plot", str(tmp / "straight")]) == 0
    for stem in ("speed_map", "max_speed"):
        for ext in ("png", "svg"):
            assert (tmp / "straight" / f"{stem}.{ext}").stat().st_size > 1000
    assert cli.main(["plot", str(tmp)]) == 2


def test_cli_sweep_prints_the_summary(straight, capsys):
    tmp, cfg, _, _ = straight
    # one process: it reuses the executables the fixture compiled (the workers: test_worker_processes_...)
    assert cli.main(["sweep", cfg.path, "--out", str(tmp / "cli"), "--no-progress", "--json", "--workers", "1"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["complete"] and s["max_feasible_speed"]["baseline"] == pytest.approx(0.25)
    assert (tmp / "cli" / "speed_map.png").is_file() and (tmp / "cli" / "max_speed.svg").is_file()


@pytest.mark.parametrize("over, match", [
    ({"colour": 1}, "colour: unknown sweep field"),
    ({"points": [{"step_length": 0.2, "t_ss": -1.0}]}, r"t_ss: -1.0 is outside the allowed range"),
    ({"points": [{"stride": 0.2}]}, "stride: not a gait parameter"),
    ({"grid": {"step_length": [0.1]}}, "give exactly one"),
    ({"methods": ["fast"]}, "methods: 'fast'"),
    ({"upper_body": "arms"}, r"upper_body: 'arms' \(allowed fixed, momentum\)"),
    ({"chunk": 0}, "chunk: 0 must be an integer >= 1"),
    ({"points": [{"step_duration": 0.9, "ds_share": 1.5}]}, "ds_share: 1.5 is outside"),
    ({"limits": {"tau_scale": -1}}, r"limits.tau_scale: -1.0 must be >= 1e-06"),
    ({"limits": {"limit_backoff": 1.5}}, r"limits.limit_backoff: 1.5 is outside the allowed range \(0, 1\]"),
    ({"limits": {"effort": 2}}, "limits.effort: unknown"),
    ({"refine": {"stride": 4}}, "refine: needs a grid with exactly two axes .* sweep is a points list"),
    ({"refine": {"levels": 3}}, "refine: .* must be a mapping with stride"),
    ({"points": None, "grid": {"step_length": [0.1, 0.2], "step_duration": [0.8, 0.9]}, "refine": {"stride": 3}},
     "refine.stride: 3 must be a power of two"),
    ({"points": None, "grid": {"step_length": [0.1, 0.2], "step_duration": [0.8, 0.9]},
      "refine": {"stride": 2, "continuation": "yes"}}, "refine.continuation: 'yes' must be true or false"),
    ({"points": None, "grid": {"step_length": [0.1, 0.2], "step_duration": 0.9}, "refine": {"stride": 2}},
     "refine: needs a grid with exactly two axes of more than one value .*grid has 1"),
])
def test_bad_sweep_configs_are_refused_with_the_field(tmp_path, over, match, capsys):
    p = _write(tmp_path, "bad", **over)
    with pytest.raises(SweepConfigError, match=match):
        load_sweep(p)
    assert cli.main(["sweep", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "error:" in capsys.readouterr().err


GRID = {"step_length": {"start": 0.1, "stop": 0.9, "num": 9}, "step_duration": {"start": 0.5, "stop": 1.1, "num": 3},
        "ds_share": 0.22}


def test_refined_sweep_matches_brute_force_and_resumes(straight):
    """A refined grid against the brute-force one (the baseline: the cheapest planner, the
    refinement is the same for every method): the planned rows are the brute-force rows, the
    inferred ones have their reasons, the frontier and the fastest gait are the same; an
    interrupted refinement resumes to the same table."""
    from jaxcam.maps import _frontier

    tmp, _, _, _ = straight
    brute = load_sweep(_write(tmp, "grid_brute", methods=["baseline"], points=None, grid=GRID))
    fine = load_sweep(_write(tmp, "grid_refined", methods=["baseline"], points=None, grid=GRID, refine={"stride": 4}))
    sb = run_sweep(brute, tmp / "grid_brute", progress=False)
    whole = run_sweep(fine, tmp / "grid_whole", progress=False)
    first = run_sweep(fine, tmp / "grid_refined", progress=False, max_chunks=3)  # interrupted in level 0 or 1
    assert not first["complete"]
    sr = run_sweep(fine, tmp / "grid_refined", resume=True, progress=False)
    assert sr["complete"] and sr["grid_size"] == 27 == sb["grid_size"] and sb["evaluated"] == 27
    assert 0 < sr["evaluated"] == whole["evaluated"] < 27
    assert _results(read_table(tmp / "grid_refined" / "table.csv")) == _results(read_table(tmp / "grid_whole" / "table.csv"))
    rb, rr = read_table(tmp / "grid_brute" / "table.csv"), read_table(tmp / "grid_refined" / "table.csv")
    assert [r["gait_index"] for r in rr] == [r["gait_index"] for r in rb]
    for a, b in zip(rr, rb):
        assert a["reason"] == b["reason"] and a["feasible"] == b["feasible"], (a, b)
        if a["evaluation"] == "inferred":
            assert math.isnan(a["qdot_ratio_max"])
            continue
        for k in RESULT_COLUMNS:
            if isinstance(b[k], float) and math.isfinite(b[k]):
                assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-12), k
    assert {r["evaluation"] for r in rr} == {"evaluated", "inferred"}
    for f, g in zip(_frontier(rr), _frontier(rb)):
        np.testing.assert_array_equal(f, g)
    assert sr["max_feasible_speed"] == sb["max_feasible_speed"]
    assert cli.main(["plot", str(tmp / "grid_refined")]) == 0  # inferred tiles drawn apart


def test_refined_sweep_over_a_pool_gives_the_sequential_table(straight, monkeypatch):
    """With workers, each method goes on to its next refinement level as soon as
    its own level is done, a task handed out as a worker is free
    (:func:`jaxcam.sweep.next_method`): the table is the sequential one, also
    interrupted and resumed. A one-thread pool stands in for the worker processes: the same
    submit and futures, so the scheduling, not the parallelism (two chunk
    executables running at once in one process hung XLA:CPU here; the
    processes themselves: test_worker_processes_write_the_same_table)."""
    import concurrent.futures as cf
    import contextlib

    from jaxcam import sweep

    tmp, _, _, _ = straight
    grid = {"step_length": {"start": 0.1, "stop": 0.9, "num": 5}, "step_duration": {"start": 0.6, "stop": 1.0, "num": 3},
            "ds_share": 0.22}
    cfg = load_sweep(_write(tmp, "grid_pool", points=None, grid=grid, refine={"stride": 2}))
    seq = run_sweep(cfg, tmp / "pool_seq", progress=False)
    events = []

    @contextlib.contextmanager
    def threads(n):
        with cf.ThreadPoolExecutor(1) as pool:
            submit = pool.submit

            def logged(fn, cfg, idx, m, path):
                events.append(("submit", m))
                return submit(lambda: (fn(cfg, idx, m, path), events.append(("done", m)))[0])

            pool.submit = logged
            yield pool

    monkeypatch.setattr(sweep, "worker_pool", threads)
    first = run_sweep(cfg, tmp / "pool", progress=False, workers=2, max_chunks=3)
    assert not first["complete"]
    assert [e for e in events if e[0] == "submit"] == [("submit", "cam"), ("submit", "baseline"), ("submit", "cam")]
    assert events.index(("done", "cam")) < events.index(("submit", "cam"), 1)  # the second after the first's build
    done = run_sweep(cfg, tmp / "pool", resume=True, progress=False, workers=2)
    assert done["complete"] and seq["complete"] and done["evaluated"] == seq["evaluated"]
    assert _results(read_table(tmp / "pool" / "table.csv")) == _results(read_table(tmp / "pool_seq" / "table.csv"))
    assert {e[1] for e in events} == {"baseline", "cam"}


def test_a_free_worker_gets_the_costliest_task_it_can_start_at_once():
    """The refinement's dispatch rule (sweep.next_method) step by step, as two
    workers meet it: the methods compile side by side; while one executable is
    being built the other method's tasks go on; a method whose executable is
    built goes first; a task that must wait is handed out only when nothing
    else can start."""
    from jaxcam.sweep import next_method

    q = {"baseline": ["b1", "b2"], "cam": ["c1", "c2"]}
    assert next_method(q, {}, set()) == "cam"  # the costliest first: the longest compile starts first
    assert next_method(q, {"cam": 1}, set()) == "baseline"  # the other worker compiles the other method
    assert next_method(q, {"cam": 1}, {"baseline"}) == "baseline"  # not a second worker waiting on cam's compile
    assert next_method({"baseline": [], "cam": ["c2"]}, {"cam": 1}, {"baseline"}) == "cam"  # nothing else: wait
    assert next_method(q, {"cam": 1, "baseline": 1}, {"baseline", "cam"}) == "cam"  # both built: the costly one
    assert next_method({"baseline": ["b2"], "cam": []}, {"cam": 1}, {"cam"}) == "baseline"
    assert next_method({"baseline": [], "cam": []}, {}, {"cam"}) is None
    assert next_method({"swing": ["s"], "ecmp": ["e"], "baseline": ["b"]}, {"swing": 1, "ecmp": 1}, set()) == "baseline"


def test_limit_rounds_on_the_host_are_the_while_loop():
    """validate.run_rounds: the sweep's host loop over the round's pieces and the
    lax.while_loop of plan_within_limits give the same rounds, bit for bit, the
    first round alone checking its start; a toy round whose members need 0 to 3
    rounds (the cap stops the last)."""
    import jax
    import jax.numpy as jnp

    from jaxcam.validate import LimitRounds, run_rounds

    def plan(scale, start, need, check):
        return start * scale + jnp.where(check, 100.0, 0.0)

    def dense(cp, need):
        return jnp.where(need, cp * cp, -1.0)

    def update(c, cp, m):
        keep = jnp.where(c.need, cp, c.cp)
        need = (keep > 1.0) & (c.r < 2)
        return LimitRounds(c.r + 1, keep, jnp.where(need, 0.5 * c.scale, c.scale), keep, jnp.where(c.need, m, c.m),
                           need, c.its + c.need.astype(jnp.int32))

    start = jnp.asarray([0.5, 3.0, 9.0, 40.0, 0.1])
    check = jnp.asarray([False, False, False, False, True])
    c0 = LimitRounds(jnp.zeros((), jnp.int32), start, jnp.ones(5), jnp.zeros(5), jnp.zeros(5), jnp.ones(5, bool),
                     jnp.zeros(5, jnp.int32))
    host = run_rounds(plan, dense, update, c0, check, on_host=True)
    loop = jax.jit(lambda c0, check: run_rounds(plan, dense, update, c0, check))(c0, check)
    for a, b in zip(host, loop):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(host.its), [1, 3, 3, 3, 3])
    assert float(host.cp[4]) == pytest.approx(100.1 * 0.5 * 0.25)  # checked once (+100); scaled by 1/2, then 1/4


def test_worst_counts_a_nan_as_infinite():
    """validate.worst: a NaN (an IK sample given up on) is the worst residual,
    eagerly and inside a fused program, as the metrics need."""
    import jax
    import jax.numpy as jnp

    from jaxcam.validate import worst

    x = jnp.asarray([1e-11, 3.0, jnp.nan, 2e16, jnp.nan])
    assert float(worst(x)) == math.inf
    assert float(jax.jit(lambda x: jnp.maximum(worst(x * 2.0), 0.5))(x)) == math.inf
    assert float(worst(jnp.asarray([1e-11, 3.0]))) == 3.0


def test_grid_expansion_and_derived_timings(tmp_path):
    p = _write(tmp_path, "grid", points=None)
    cfg_d = yaml.safe_load(p.read_text())
    cfg_d.pop("points", None)
    cfg_d["grid"] = {"step_length": {"start": 0.1, "stop": 0.3, "num": 3}, "step_duration": [0.8, 1.0],
                     "ds_share": 0.25}
    p.write_text(yaml.safe_dump(cfg_d, sort_keys=False))
    cfg = load_sweep(p)
    assert len(cfg.rows) == 6
    np.testing.assert_allclose([r["step_length"] for r in cfg.rows], [0.1, 0.1, 0.2, 0.2, 0.3, 0.3])
    np.testing.assert_allclose([r["t_ds"] / (r["t_ss"] + r["t_ds"]) for r in cfg.rows], 0.25)
    np.testing.assert_allclose([r["t_ss"] + r["t_ds"] for r in cfg.rows], [0.8, 1.0] * 3)


@pytest.mark.parametrize("name", ["default", "full"])
def test_shipped_sweep_files_are_refined_maps_at_the_full_resolution(name):
    """The README's main job and the full map load, and both are refined grids
    at full.yaml's spacing (5.5 mm x 8 ms, within a few per cent)."""
    from pathlib import Path

    cfg = load_sweep(Path(__file__).parents[1] / "configs" / "sweeps" / f"{name}.yaml")
    assert cfg.refine_stride == 8 and cfg.methods == ("baseline", "cam")
    L = np.unique([r["step_length"] for r in cfg.rows])
    T = np.unique(np.round([r["t_ss"] + r["t_ds"] for r in cfg.rows], 12))
    assert cfg.grid_shape[:2] == (L.size, T.size) and len(cfg.rows) == L.size * T.size
    np.testing.assert_allclose(np.diff(L), 0.0055, rtol=0.02)
    np.testing.assert_allclose(np.diff(T), 0.0080, rtol=0.03)


def test_refined_levels_start_from_a_coarser_neighbour(straight):
    """Continuation in a refined sweep (refine.continuation, default true): a gait
    of level 1 starts Algorithm 1 from the converged state of the nearest gait
    that level 0 planned (its state file beside its part) and reaches the cold
    start's plan in fewer iterations: the same verdict, the CoP margin within
    the tolerance (the swing QPs are polished, so the fixed point does not
    depend on the start; unpolished, the margin moved 0.7 mm here). With
    ``continuation: false`` it starts cold. Parts are computed one by one
    (compute_part, the workers' entry point) with the executable the
    `straight` fixture compiled."""
    from jaxcam.sweep import compute_part, state_path

    tmp, _, _, _ = straight
    grid = {"step_length": {"start": 0.15, "stop": 0.25, "num": 3}, "step_duration": [0.8, 0.9], "ds_share": 0.22}
    on = load_sweep(_write(tmp, "cont_on", methods=["cam"], points=None, grid=grid, refine={"stride": 2}))
    off = load_sweep(_write(tmp, "cont_off", methods=["cam"], points=None, grid=grid,
                            refine={"stride": 2, "continuation": False}))
    assert on.continuation and not off.continuation
    a, b = on.gait_at((0, 0)), on.gait_at((1, 0))
    rows = {}
    for name, cfg in (("on", on), ("off", off)):
        parts = tmp / f"cont_{name}_parts"
        parts.mkdir()
        compute_part(cfg, [a], "cam", parts / "part_r00_00000_cam.csv")
        assert state_path(parts / "part_r00_00000_cam.csv").is_file()
        compute_part(cfg, [b], "cam", parts / "part_r01_00000_cam.csv")
        rows[name] = read_table(parts / "part_r01_00000_cam.csv")[0]
    warm, cold = rows["on"], rows["off"]
    assert warm["start_gait"] == a and cold["start_gait"] == -1
    assert warm["converged"] and cold["converged"] and warm["reason"] == cold["reason"]
    assert warm["iterations"] < cold["iterations"]
    assert abs(warm["cop_margin_min"] - cold["cop_margin_min"]) <= on.tol


def test_level_points_are_ordered_by_the_cost_of_their_coarser_neighbours(tmp_path):
    """by_difficulty: a level's points sorted by what their nearest coarser-level gait
    cost, the costliest first (Algorithm 1 iterations; an unreachable gait gives up
    at once; ties in grid order); rows of this level or finer are not read
    (resume-stable)."""
    from jaxcam.sweep import by_difficulty

    # 5 x 5: the test's points read the same whichever axis the config puts first
    grid = {"step_length": {"start": 0.1, "stop": 0.5, "num": 5}, "step_duration": {"start": 0.6, "stop": 1.0, "num": 5},
            "ds_share": 0.22}
    cfg = load_sweep(_write(tmp_path, "order", methods=["cam"], points=None, grid=grid, refine={"stride": 2}))

    def row(point, reason, its, qp=1, level=0, method="cam"):
        return {"gait_index": str(cfg.gait_at(point)), "method": method, "reason": reason, "iterations": str(its),
                "qp_status_max": str(qp), "_level": level}

    rows = [row((0, 0), "feasible", 3), row((4, 0), "ik_unreachable", 1), row((2, 2), "feasible", 9, qp=2),
            row((0, 2), "feasible", 5),
            row((1, 0), "ik_unreachable", 1, level=1),  # this level's own: not read
            row((2, 1), "ik_unreachable", 1, method="baseline")]  # another method's: not read
    points = [(3, 0), (2, 1), (1, 0), (3, 2)]
    # nearest coarser gaits: (4, 0) unreachable, 1 iteration; (2, 2) 9 iterations;
    # (0, 0) 3 iterations; (2, 2)
    assert by_difficulty(cfg, "cam", points, 1, rows) == [(2, 1), (3, 2), (1, 0), (3, 0)]
    assert by_difficulty(cfg, "cam", points, 0, rows) == points  # nothing coarser: grid order
