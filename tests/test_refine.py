"""Frontier refinement (jaxcam.refine) on label fields with a known answer: the
brute-force field is the oracle, the planner is not involved."""

import numpy as np
import pytest

from jaxcam import refine


def field(shape, island=None):
    """A speed map's shape: a velocity limit beyond a slanted frontier, a CoP
    corner at short, fast steps, and optionally a round island (centre, radius)."""
    x, y = np.meshgrid(np.linspace(0, 1, shape[0]), np.linspace(0, 1, shape[1]), indexing="ij")
    lab = np.full(shape, "feasible", dtype=object)
    lab[(x < 0.12) & (y < 0.3)] = "cop_outside_sole"
    if island is not None:
        (cx, cy), r = island
        lab[(x - cx) ** 2 + (y - cy) ** 2 < r**2] = "not_converged"
    lab[x > 0.3 + 0.5 * y] = "joint_velocity_limit"
    return lab


def run(lab, stride):
    """Refine against the field: (planned labels, inferred field, points planned)."""
    labels, levels = {}, []
    while (nxt := refine.schedule(lab.shape, stride, labels)) is not None:
        level, points = nxt
        assert all(p not in labels for p in points)  # a point is planned once
        levels.append(level)
        labels |= {p: lab[p] for p in points}
    assert levels == sorted(set(levels))  # level by level (one with nothing new is skipped)
    out = refine.infer(lab.shape, stride, labels)
    return labels, np.array([[out[(i, j)] for j in range(lab.shape[1])] for i in range(lab.shape[0])], dtype=object)


@pytest.mark.parametrize("shape", [(2, 2), (5, 3), (9, 9), (17, 13), (40, 33)])
@pytest.mark.parametrize("stride", [2, 4, 8, 16])
def test_refinement_reproduces_the_brute_force_field(shape, stride):
    lab = field(shape)
    labels, got = run(lab, stride)
    assert (got == lab).all()
    for p, v in labels.items():  # planned points keep their own label
        assert got[p] == v


def test_refinement_plans_a_fraction_of_a_large_grid():
    lab = field((101, 100))
    labels, got = run(lab, 8)
    assert (got == lab).all()
    assert len(labels) < 0.12 * lab.size


def test_every_frontier_is_between_planned_points():
    """Law: wherever two grid neighbours differ in the inferred field, both were planned."""
    lab = field((33, 29), island=((0.2, 0.7), 0.15))
    labels, got = run(lab, 8)
    for i in range(lab.shape[0]):
        for j in range(lab.shape[1]):
            for q in ((i + 1, j), (i, j + 1)):
                if q[0] < lab.shape[0] and q[1] < lab.shape[1] and got[i, j] != got[q]:
                    assert (i, j) in labels and q in labels, ((i, j), q)


def test_an_island_larger_than_a_coarse_cell_is_found_and_a_smaller_one_may_not_be():
    big = field((101, 100), island=((0.15, 0.7), 0.1))  # ~20 points across, stride 8
    assert (run(big, 8)[1] == big).all()
    small = field((101, 100), island=((0.15, 0.7), 0.03))  # ~6 points across, inside one 16-cell
    _, got = run(small, 16)
    assert (small == "not_converged").sum() > 0 and (got == "not_converged").sum() == 0  # the documented blind spot
    assert (run(small, 4)[1] == small).all()


def test_the_schedule_replays_from_any_subset_of_a_level():
    """Resume: the next level depends only on the labels of finished levels;
    a half-finished level is given again whole, the same points in the same order."""
    lab = field((17, 13))
    labels = {}
    while (nxt := refine.schedule(lab.shape, 4, labels)) is not None:
        level, points = nxt
        half = {p: lab[p] for p in points[: len(points) // 2]}
        assert refine.schedule(lab.shape, 4, labels | half) == (level, points)
        labels |= {p: lab[p] for p in points}
    with pytest.raises(ValueError, match="not complete"):
        refine.infer(lab.shape, 4, {})


@pytest.mark.parametrize("bad", [0, 1, 3, 6, -4, 2.0, "8", True])
def test_stride_must_be_a_power_of_two(bad):
    with pytest.raises(ValueError, match="refine.stride"):
        refine.check_stride(bad)
