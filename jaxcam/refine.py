"""Frontier refinement of a 2D gait grid: plan only where the verdict changes.

A sweep with a ``refine: {stride: S}`` block (S a power of two) does not plan
every gait of its grid. Per method it first plans the coarse lattice, every
S-th grid point on each axis (and the last one). Each cell of that lattice
whose four corners agree (the same reason code, so the same verdict) is
taken as uniform: its inner grid points are *inferred* with the corners'
reason. Each cell whose corners differ is split at stride S/2, its new
corners planned, and so on level by level down to stride 1, the full
grid's resolution. A finer cell's inference overrides a coarser one's on
their shared edge, and a planned point is never overridden.

What it cannot see: a region of another verdict that fits inside one coarse
cell without touching a corner (an island of infeasibility within feasible
gaits, say). The stride bounds the size of what can be missed; the
benchmark (``experiments/benchmarks/bench_sweep.py``) compares the refined
frontier against brute-force columns.

Everything here is host-side bookkeeping on index pairs ``(i, j)`` of a
grid of ``shape = (n0, n1)``; :func:`schedule` replays the refinement from
the labels known so far, so an interrupted sweep resumes to the same levels
and the same point sets.
"""

from __future__ import annotations

from typing import Iterator

Point = tuple[int, int]


def check_stride(stride) -> int:
    """The refinement stride: a power of two >= 2 (a clear error otherwise)."""
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 2 or stride & (stride - 1):
        raise ValueError(f"refine.stride: {stride!r} must be a power of two >= 2 (e.g. 8)")
    return stride


def lattice(n: int, s: int) -> list[int]:
    """Every s-th index of an axis of n points, and its last one."""
    return sorted(set(range(0, n, s)) | {n - 1})


def _split(a: int, b: int, s: int) -> list[int]:
    """The stride-s lattice points of the closed range [a, b] (a, b on the 2s lattice)."""
    return sorted({a, b} | set(range(a + s, b, s)))


def _corners(c) -> list[Point]:
    i0, i1, j0, j1 = c[:4]
    return sorted({(i0, j0), (i0, j1), (i1, j0), (i1, j1)})


def _inner(c) -> Iterator[Point]:
    i0, i1, j0, j1 = c[:4]
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            yield i, j


def _boundary(c) -> Iterator[Point]:
    i0, i1, j0, j1 = c[:4]
    for i in range(i0, i1 + 1):
        yield i, j0
        yield i, j1
    for j in range(j0 + 1, j1):
        yield i0, j
        yield i1, j


def _cells(ii: list[int], jj: list[int], s: int) -> list:
    """The cells (i0, i1, j0, j1, stride) between consecutive lattice lines."""
    return [(a, b, c, d, s) for a, b in zip(ii, ii[1:] or ii) for c, d in zip(jj, jj[1:] or jj)]


def _replay(shape: tuple[int, int], stride: int, labels: dict[Point, str]):
    """Replay the refinement from the labels known so far.

    Returns (level, points new at this level, uniform cells): the first
    level whose points are not all labelled, or (None, [], cells) when the
    refinement is complete. A cell (i0, i1, j0, j1, s) is uniform when every
    planned point on its closed boundary has one label (its corners at
    least); otherwise it is split at s / 2 and its new corners planned. A
    uniform cell on whose boundary a neighbour's refinement later plans a
    point of another label is split too, so a frontier that reaches an edge
    is followed into the cell."""
    s = stride
    active = _cells(lattice(shape[0], s), lattice(shape[1], s), s)
    seen: set[Point] = set()
    uniform: set = set()
    level = 0

    def label_set(c):
        return {labels[p] for p in _boundary(c) if p in seen}

    def split(c):
        i0, i1, j0, j1, s = c
        if i1 - i0 <= 1 and j1 - j0 <= 1:
            return []  # a unit cell: nothing inside to plan
        h = max(s // 2, 1)
        return _cells(_split(i0, i1, h), _split(j0, j1, h), h)

    while active:
        new = sorted({p for c in active for p in _corners(c)} - seen)
        if any(p not in labels for p in new):
            return level, new, uniform
        seen |= set(new)
        children = []
        for c in active:
            if len(label_set(c)) == 1:
                uniform.add(c)
            else:
                children += split(c)
        for c in sorted(uniform):
            if len(label_set(c)) > 1:  # a neighbour's planned point of another label on its edge
                uniform.discard(c)
                children += split(c)
        active = sorted(set(children))
        level += 1
    return None, [], uniform


def schedule(shape: tuple[int, int], stride: int, labels: dict[Point, str]) -> tuple[int, list[Point]] | None:
    """The next level to plan: (level, its new points in a fixed order), the
    points already labelled included (their chunks are on disk); None when
    the refinement is complete."""
    level, new, _ = _replay(shape, stride, labels)
    return None if level is None else (level, new)


def infer(shape: tuple[int, int], stride: int, labels: dict[Point, str]) -> dict[Point, str]:
    """Every grid point's label once the refinement is complete: the planned
    labels, and for the rest the label of the uniform cell holding them."""
    level, new, uniform = _replay(shape, stride, labels)
    if level is not None:
        raise ValueError(f"infer: the refinement is not complete (level {level} has {len(new)} points to plan)")
    out: dict[Point, str] = {}
    for c in uniform:
        (lab,) = {labels[p] for p in _corners(c)}
        for p in _inner(c):
            out.setdefault(p, lab)
    missing = [(i, j) for i in range(shape[0]) for j in range(shape[1]) if (i, j) not in out and (i, j) not in labels]
    assert not missing, missing[:3]  # every point lies in a uniform cell or was planned
    out.update(labels)
    return out
