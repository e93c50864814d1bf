"""`jaxcam validate` on a tiny sweep: MJX rollouts of its gaits, the table's mjx columns, the summary."""

import json
import shutil

import numpy as np
import pytest

from jaxcam import cli, rollout
from jaxcam.mjx_validate import AGREEMENT, agreement, choose_gaits, format_agreement, mjx_success
from jaxcam.sweep import collect, read_table


# the baseline: the cheapest planner to compile, and the method whose CoP error (eq. 6)
# MJX must reproduce; the CAM-aware plans are rolled out by `jaxcam validate` the same way
METHOD = "baseline"


@pytest.fixture(scope="module")
def validated(straight, tmp_path_factory):
    """The shared tiny sweep (conftest), copied, then `jaxcam validate --method baseline` on it."""
    tmp, cfg, _, before = straight
    out = tmp_path_factory.mktemp("mjx") / "sweep"
    shutil.copytree(tmp / "straight", out)
    code = cli.main(["validate", str(out), "--n", "2", "--method", METHOD, "--batch", "2", "--no-progress", "--json"])
    return cfg, out, before, code


@pytest.mark.slow  # the longest default case (265 s of one worker: a replan and an MJX compile); test_rollout's stay
def test_validate_writes_the_mjx_columns_and_summary(validated):
    cfg, out, before, code = validated
    assert code == 0
    mjx = read_table(out / "mjx_table.csv")
    assert list(mjx[0]) == ["gait_index", "method", "sweep_feasible", "plan_ik_ok", *rollout.METRIC_KEYS,
                            "mjx_success"]
    feasible = {(r["gait_index"], r["method"]) for r in before if r["feasible"]}
    gaits = sorted({r["gait_index"] for r in mjx})
    ok = [r for r in before if r["method"] == METHOD and r["feasible"]]
    assert len(gaits) == min(2, len(ok)) and 1 not in gaits  # the unreachable 1.2 m step is never rolled out
    assert all((g, METHOD) in feasible for g in gaits)
    assert max(ok, key=lambda r: (r["speed"], -r["gait_index"]))["gait_index"] in gaits  # the fastest
    assert {r["method"] for r in mjx} == {METHOD} and len(mjx) == 2
    for r in mjx:
        assert r["sweep_feasible"] == ((r["gait_index"], r["method"]) in feasible)
        assert r["mjx_ok"] and not r["mjx_fell"], r  # short, slow steps: Talos walks them
        assert 0.99 < r["mjx_fz_mean_over_mg"] < 1.01  # the floor carries the weight on average
        assert r["mjx_torque_sat_share"] == 0.0 and r["mjx_torque_sat_longest"] == 0.0
        assert r["mjx_success"] == mjx_success(r)
    # the confusion table of the sweep's verdicts against the MJX outcomes
    agree = json.loads((out / AGREEMENT).read_text())
    c = agree["per_method"][METHOD]
    assert c["validated"] == 2 and sum(c[k] for k in c if k.endswith(("_success", "_failure"))) == 2
    assert c["feasible_success"] == sum(r["mjx_success"] for r in mjx)
    # the physics: the CoP measured from MJX's contact forces deviates from the desired
    # one as the multi-body model of the plan predicted (eq. 6, the sweep's cop_err columns)
    plan = {(r["gait_index"], r["method"]): r for r in before}
    for r in mjx:
        predicted = plan[(r["gait_index"], r["method"])]["cop_err_mean_x"]
        assert abs(r["mjx_cop_err_mean_x"] - predicted) < 0.25 * predicted + 2e-3, (r, predicted)
    # table.csv: the sweep's columns unchanged, mjx columns added (empty where not validated)
    after = read_table(out / "table.csv")
    nan = lambda v: "nan" if isinstance(v, float) and np.isnan(v) else v  # noqa: E731
    for a, b in zip(after, before):
        assert {k: nan(v) for k, v in a.items() if not k.startswith("mjx_")} == {k: nan(v) for k, v in b.items()}
        assert (a["mjx_ok"] != "") == (a["gait_index"] in gaits and a["method"] == METHOD)
    summary = json.loads((out / "mjx_summary.json").read_text())
    for m in (METHOD,):
        pm = summary["per_method"][m]
        sf = [r for r in mjx if r["method"] == m and r["sweep_feasible"]]
        assert pm["sweep_feasible"] == len(sf) and pm["mjx_passed"] == sum(r["mjx_ok"] for r in sf)
    assert (out / "mjx_cop.png").is_file()
    # rebuilding the table (a resumed sweep) keeps the rollouts' columns
    collect(out, cfg)
    assert "mjx_ok" in read_table(out / "table.csv")[0]


def test_choose_gaits_spreads_over_speed_and_keeps_each_fastest():
    rows = [{"gait_index": i, "method": m, "feasible": f, "speed": s}
            for i, (s, fb, fc) in enumerate([(0.1, 1, 1), (0.2, 1, 1), (0.3, 1, 1), (0.4, 0, 1), (0.5, 0, 0)])
            for m, f in (("baseline", fb), ("cam", fc))]
    assert choose_gaits(rows, ("baseline", "cam"), 2) == [2, 3]  # each method's fastest feasible
    assert choose_gaits(rows, ("baseline", "cam"), 3) == [0, 2, 3]
    assert choose_gaits(rows, ("baseline",), 10) == [0, 1, 2]
    assert choose_gaits([r | {"feasible": False} for r in rows], ("cam",), 3) == []


def test_validate_refuses_bad_arguments(tmp_path, capsys):
    assert cli.main(["validate", str(tmp_path)]) == 2
    assert "neither a plan.npz nor" in capsys.readouterr().err
    assert cli.main(["validate", str(tmp_path), "--method", "ecmp"]) == 2
    assert "--method" in capsys.readouterr().err
    assert cli.main(["validate", str(tmp_path), "--dt", "0.01"]) == 2
    assert "--dt" in capsys.readouterr().err


def test_agreement_counts_the_confusion_table():
    """An MJX success needs standing, foothold within 2 cm, no motor clipped over
    20 ms and slip within 1 cm; agreement = (feasible and success + infeasible and
    failure) / validated, per method."""
    good = {"mjx_ok": True, "mjx_foothold_err_max": 0.019, "mjx_torque_sat_longest": 0.0, "mjx_slip_max": 0.002}
    assert mjx_success(good)
    for k, v in [("mjx_ok", False), ("mjx_foothold_err_max", 0.021), ("mjx_torque_sat_longest", 0.022),
                 ("mjx_slip_max", 0.011)]:
        assert not mjx_success(good | {k: v}), k
    rows = [{"method": "cam", "sweep_feasible": f, "mjx_success": ok}
            for f, ok in [(True, True), (True, True), (True, False), (False, True), (False, False)]]
    a = agreement(rows, ("cam",))["per_method"]["cam"]
    assert (a["feasible_success"], a["feasible_failure"], a["infeasible_success"], a["infeasible_failure"]) == (2, 1, 1, 1)
    assert a["agreement"] == pytest.approx(3 / 5) and a["validated"] == 5
    assert "agreement 60.0 %" in format_agreement(agreement(rows, ("cam",)))


def test_importing_the_rollouts_prints_nothing():
    """MJX's optional Warp backend is absent here; its import messages stay quiet."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", "import jaxcam.rollout"], capture_output=True, text=True, check=True)
    assert out.stdout == "" and "warp" not in out.stderr.lower()
