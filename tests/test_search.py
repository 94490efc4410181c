"""Grid and random search: each point's validation loss, compiled once, resumed exactly."""

import numpy as np
import pytest

import tasks
from diffnav import search as S
from diffnav import tune as T
from diffnav.robot import params as P

SURFACE = dict(cases=((-60.0, 0.0), (25.0, 15.0)), levels=1)  # a cheap open-loop task, as in test_tune
BASELINES = [0.003, 0.006, 0.012]


def _surface():
    return tasks.get("surface", **SURFACE)


def _no_time(h):
    return {k: v for k, v in h.items() if k != "seconds"}


def test_grid_search_measures_every_point_on_the_validation_worlds_compiled_once():
    task = _surface()
    before = T.TRACES["val"]
    res = S.search(task, values={"peering.baseline": BASELINES}, val_robots=2, seed=1, progress=False)
    assert T.TRACES["val"] - before <= 1  # one validation program for the start and every point
    val = T.validation(task, robots=2, seed=1)
    base = task.setup(quick=True)[1]
    direct = [val(P.replace(base, {"peering.baseline": b})) for b in BASELINES]
    assert res.history["val_loss"] == direct and res.points == 3
    assert [p["peering.baseline"] for p in res.history["values"]] == BASELINES
    assert res.start_val_loss == val(base)
    assert res.best_val_loss == min(direct + [res.start_val_loss])
    if res.best_val_loss < res.start_val_loss:
        assert float(res.params.peering.baseline) == pytest.approx(BASELINES[int(np.argmin(direct))])
    assert val(res.params) == res.best_val_loss


def test_random_search_draws_inside_the_ranges_and_resumes_exactly(tmp_path):
    task = _surface()
    kw = dict(names=("peering.baseline",), val_robots=2, seed=2, progress=False)
    full = S.search(task, points=4, **kw)
    r = P.ranges(task.setup(quick=True)[1])["peering.baseline"]._replace(low=0.001, high=0.0105, low_open=False)
    drawn = [p["peering.baseline"] for p in full.history["values"]]  # inside the task's bounds, 1-10.5 mm
    assert len(set(drawn)) == 4 and all(r.contains(np.asarray(x)) for x in drawn)
    assert drawn == [p["peering.baseline"] for p in S.random_points({"peering.baseline": r}, 4, seed=2)]
    # stopped after 2 points, then resumed to 4: the same points, losses and best
    d = str(tmp_path / "run")
    half = S.search(task, points=2, checkpoint=d, every=1, **kw)
    assert half.points == 2
    resumed = S.search(task, points=4, checkpoint=d, resume=True, **kw)
    assert _no_time(resumed.history) == _no_time(full.history)
    assert resumed.best_val_loss == full.best_val_loss
    assert float(resumed.params.peering.baseline) == float(full.params.peering.baseline)
    # another run's settings, or a corrupt file: refused, and the file left as it is
    with pytest.raises(ValueError, match="another run"):
        S.search(task, points=4, checkpoint=d, resume=True, **{**kw, "seed": 3})
    saved = (tmp_path / "run" / "search.pkl").read_bytes()
    with pytest.raises(ValueError, match="already holds a search run"):  # a new run there: not written over
        S.search(task, points=4, checkpoint=d, **kw)
    assert (tmp_path / "run" / "search.pkl").read_bytes() == saved
    path = tmp_path / "run" / "search.pkl"
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot be read"):
        S.search(task, points=4, checkpoint=d, resume=True, **kw)
    assert path.read_bytes() == b"not a checkpoint"


@pytest.mark.parametrize("kwargs, match", [
    (dict(values={"peering.baseline": [0.01]}, points=3), "exactly one"),
    (dict(), "exactly one"),
    (dict(values={"peering.baseline": [0.01, 0.2]}), r"peering.baseline must be values in"),
    (dict(values={"peering.baseline": []}), r"peering.baseline must be values in"),
    (dict(values={"centring.gain": [1.0]}), "unknown parameter 'centring.gain'"),
    (dict(points=0, names=("peering.baseline",)), "points must be an integer >= 1"),
    (dict(points=3), "declares no tunable parameters"),
    (dict(points=3, names=("peering.baseline",), budget_s=-1.0), "budget_s"),
    (dict(points=3, names=("peering.baseline",), resume=True), "resume=True needs checkpoint"),
])
def test_bad_search_options_are_refused_before_compiling(kwargs, match):
    before = dict(T.TRACES)
    with pytest.raises(ValueError, match=match):
        S.search(_surface(), progress=False, **kwargs)
    assert T.TRACES == before


def test_random_points_are_drawn_inside_bounds_and_an_unbounded_range_needs_them():
    task = tasks.get("clutter")
    kw = dict(points=2, names=("seek.goal_x",), progress=False)
    with pytest.raises(ValueError, match="no finite declared range"):
        S.search(task, **kw)
    with pytest.raises(ValueError, match=r"bounds: seek.goal_x must be \(low, high\)"):
        S.search(task, bounds={"seek.goal_x": (5.0, 3.0)}, **kw)
    with pytest.raises(ValueError, match="not among the searched names"):
        S.search(task, bounds={"centring.gain": (1.0, 2.0)}, **kw)
    r = P.Range(0.0, 20.0, low_open=True)
    pts = S.random_points({"g": r._replace(low=0.5, high=4.0, low_open=False)}, 50, seed=0)
    g = np.array([p["g"] for p in pts])
    assert np.all((g >= 0.5) & (g <= 4.0))
    assert 0.3 < np.mean(np.log(g) < np.log(np.sqrt(0.5 * 4.0))) < 0.7  # log-uniform: half below the geometric middle
