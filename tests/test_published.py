"""Published results cannot go stale.

Every value README.md and docs/*.md publish about a run sits after a
``<!-- published: KEY -->`` marker; scripts/published.py makes them. The slow tests here rerun
the runs themselves, one test per run (so the workers of pytest-xdist share them), and fail
naming the page, the key, the printed value and the fresh one; figure 3 is redrawn by
examples/mountain_car.py and its plotted data compared with the data stored next to the
committed PNG.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("_published", ROOT / "scripts" / "published.py")
published = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = published  # dataclasses look their module up
_spec.loader.exec_module(published)

PAGE = """The agent reaches 0.5 at step <!-- published: run.first_0.5 -->20 and ends at
<!-- published: run.final_x other.final_x -->-0.105, 1,458 messages.

<!-- published: run.summary -->

```text
controller spiking, 100 steps
  first x>=0.4: step 19
  wall time 4.245 s
```
"""


def test_markers_find_each_value_and_the_block_after_a_marker_line() -> None:
    found = published.markers("page.md", PAGE)
    assert [(m.keys, m.text, m.block) for m in found] == [
        (("run.first_0.5",), "20", False),
        (("run.final_x", "other.final_x"), "-0.105", False),
        (("run.summary",), "controller spiking, 100 steps\n  first x>=0.4: step 19\n"
         "  wall time 4.245 s\n", True),
    ]
    assert all(PAGE[m.start:m.end] == m.text for m in found)


def test_a_stale_value_is_named_with_page_key_and_fresh_value() -> None:
    fresh = {
        "run.first_0.5": "20", "run.final_x": "-0.105", "other.final_x": "0.535",
        # a different wall time is no difference; a different step is
        "run.summary": "controller spiking, 100 steps\n  first x>=0.4: step 19\n"
                       "  wall time 97.1 s\n",
    }
    found = published.markers("page.md", PAGE)
    assert published.differences(found, fresh) == [
        "page.md: <!-- published: other.final_x --> says -0.105, a fresh run gives 0.535"
    ]
    fresh["run.summary"] = fresh["run.summary"].replace("step 19", "step 18")
    [block] = published.differences(found, {**fresh, "other.final_x": "-0.105"})
    assert block.startswith("page.md: <!-- published: run.summary --> shows") and "step 18" in block
    assert "names no published value" in published.differences(found, {})[0]


def test_rewriting_puts_the_fresh_values_in_place() -> None:
    fresh = {"run.first_0.5": "19", "run.final_x": "0.535",
             "run.summary": "new output\n  wall time 99.0 s\n"}
    text = published.rewritten(PAGE, published.markers("page.md", PAGE), fresh)
    assert "step <!-- published: run.first_0.5 -->19 and ends at\n" in text
    assert "<!-- published: run.final_x other.final_x -->0.535, 1,458 messages" in text
    # the page's stated timing stays
    assert "```text\nnew output\n  wall time 4.245 s\n```" in text


def test_a_value_in_scientific_notation_is_one_value() -> None:
    [mk] = published.markers("p.md", "RMSE <!-- published: a.b -->1.04e-02, then e-3")
    assert mk.text == "1.04e-02"
    [mk] = published.markers("p.md", "<!-- published: a.b -->-6.42% each")
    assert mk.text == "-6.42"


def test_a_marker_without_a_value_is_an_error_naming_the_page() -> None:
    with pytest.raises(ValueError, match=r"docs/x\.md: <!-- published: a\.b --> is not followed"):
        published.markers("docs/x.md", "step <!-- published: a.b --> twenty")


def test_every_marker_in_the_pages_names_a_published_value() -> None:
    keys = published.published_keys()
    found = published.page_markers()
    unknown = [(m.page, k) for m in found for k in m.keys if k not in keys]
    assert not unknown
    # the results the README and the tutorial publish are all marked
    readme = {k for m in found if m.page == "README.md" for k in m.keys}
    assert {"spiking.summary", "tests.collected", "spiking_force.final_x", "spiking.min_x",
            "reference.first_0.4", "naive.max_x"} <= readme
    tutorial = {k for m in found if m.page == "docs/tutorial.md" for k in m.keys}
    assert {"reference_force.final_x", "spiking.near_goal", "spiking_T50.min_x"} <= tutorial


def _markers_of(name: str) -> list:
    """The pages' markers that name a key of the run ``name``, each with only those keys."""
    keys = published.run_keys(name)
    found = []
    for mk in published.page_markers():
        mine = tuple(k for k in mk.keys if k in keys)
        if mine:
            found.append(dataclasses.replace(mk, keys=mine))
    return found


def test_markers_of_a_run_keep_only_its_keys() -> None:
    found = _markers_of("spiking_T50")
    assert found and all(k.startswith("spiking_T50.") for m in found for k in m.keys)
    # the tutorial's T = 50 row publishes one value for both agents: each run checks its key
    shared = [m for m in published.page_markers() if "spiking_T50.first_0.5" in m.keys
              and "reference_T50.first_0.5" in m.keys]
    assert shared and ("reference_T50.first_0.5",) in {m.keys for m in _markers_of("reference_T50")}


def test_published_ut_and_nir_runs_use_the_inputs_of_the_tests_the_pages_name() -> None:
    # docs/spiking-node.md and docs/neuromorphic.md publish measurements on the beliefs and
    # points of these tests
    from tests.spiking.test_spiking import CASES

    assert len(published.UT_CASES) == len(CASES)
    for ours, theirs in zip(published.UT_CASES, CASES, strict=True):
        for a, b in zip(ours, theirs, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    pytest.importorskip("nir")
    from tests.neuromorphic.test_nir import round_trip_points

    np.testing.assert_array_equal(published.nir_points(), round_trip_points())


# one test per run (xdist spreads them over its workers), each rerunning its run once
@pytest.mark.slow
@pytest.mark.parametrize("name", published.run_names())
def test_published_results_of_a_run_equal_a_fresh_run(name: str) -> None:
    for module in published.needs(name):
        pytest.importorskip(module, reason=f"the run {name} needs {module}")
    found = _markers_of(name)
    assert found, f"no page publishes a result of the run {name}: drop it from published.py"
    fresh = published.fresh_run(name)
    assert set(fresh) == published.run_keys(name)
    diffs = published.differences(found, fresh)
    assert not diffs, "\n".join(diffs)


class _Collection:
    """What :func:`published.collected` reads of a finished ``pytest --collect-only -q``."""

    def __init__(self, out: str) -> None:
        self.out, self.returncode = out, 0

    def communicate(self, timeout: float) -> tuple[str, None]:
        return self.out, None


def test_a_collection_that_skipped_a_module_gives_no_count() -> None:
    assert published.collected(_Collection("a.py::t\n\n2 tests collected in 0.1s\n")) == "2"
    skipped = ("a.py::t\n\n==== short test summary info ====\n"
               "SKIPPED [1] tests/b.py:9: torch is not installed\n1 test collected in 0.1s\n")
    with pytest.raises(RuntimeError, match="not give a plain count"):
        published.collected(_Collection(skipped))


@pytest.mark.slow
def test_published_test_count_is_the_collected_count() -> None:
    try:
        count = published.collected(published.start_collecting())
    except RuntimeError as exc:  # a collection that skipped whole modules is not the suite's
        pytest.skip(f"cannot count the whole suite here: {exc}")
    found = [m for m in published.page_markers() if "tests.collected" in m.keys]
    assert found
    diffs = published.differences(found, {"tests.collected": count})
    assert not diffs, "\n".join(diffs)


@pytest.mark.slow
def test_figure3_plots_the_data_of_the_committed_png() -> None:
    pytest.importorskip("matplotlib")
    mc = published.load_example("mountain_car")
    fig = mc.figure3(mc.reference_and_spiking(goal=0.5, horizon=20, steps=100, seed=0), 0.5)
    fresh_data = mc.plotted_data(fig)
    stored_path = published.FIG3.with_suffix(".npz")
    assert published.FIG3.exists()
    with np.load(stored_path, allow_pickle=False) as stored:
        assert sorted(stored.files) == sorted(fresh_data), "figure 3 has other lines now"
        for key, data in fresh_data.items():
            np.testing.assert_allclose(
                data, stored[key], rtol=1e-9, atol=1e-12,
                err_msg=f"{stored_path.name} {key}: figure 3 now plots other data; rerun "
                        f"`python scripts/published.py --write`",
            )
    # the positions panels: 100 steps, swinging left below -1 before the goal
    positions = fresh_data["axes0.line0"]
    assert positions.shape == (100, 2) and positions[:, 1].min() < -1.0
