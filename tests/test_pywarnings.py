"""Issue 24 (Python user): a result's warnings reach ``warnings`` and progress reaches
``logging``, so that a notebook shows them.

Pinned against the result itself: each entry of ``HdaResult.warnings`` is issued once as a
``lunarhda.LunarhdaWarning`` (a ``UserWarning``), attributed to the caller's line (this
file); the package's own calls (the command line) do not issue them twice; the stages the
pipeline runs are INFO records of the ``lunarhda`` logger, the same messages a
``progress=`` callable is told.
"""
from __future__ import annotations

import logging
import warnings

import numpy as np
import pytest

import lunarhda
from lunarhda.log import LunarhdaWarning


def _coarse_dem():
    # 5 m footprint on a 2 m grid: 2.5 cells across, below the resolution rule -> a warning
    rng = np.random.default_rng(11)
    return lunarhda.Dem(rng.normal(0.0, 0.02, (40, 40)), 2.0)


def test_exported_and_a_user_warning():
    assert lunarhda.LunarhdaWarning is LunarhdaWarning
    assert issubclass(LunarhdaWarning, UserWarning)
    assert "LunarhdaWarning" in lunarhda.__all__


def test_result_warnings_are_issued_once_each_at_the_callers_line():
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        res = lunarhda.run_hda(_coarse_dem(), rng=0)
    ours = [w for w in got if issubclass(w.category, LunarhdaWarning)]
    assert res.warnings, "the coarse grid must warn (the test's premise)"
    assert any("not resolved" in m for m in res.warnings)
    assert [str(w.message) for w in ours] == list(res.warnings)       # the list is kept, and each issued once
    assert {w.filename for w in ours} == {__file__}                   # the user's line, not the library's


def test_points_and_single_shot_entry_points_warn_too():
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(0, 40, 4000), rng.uniform(0, 40, 4000), rng.normal(0, 0.02, 4000)])
    cfg = lunarhda.HdaConfig(gsd_m=2.0)
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        res = lunarhda.run_hda_points(pts, cfg, rng=0)
    ours = [str(w.message) for w in got if issubclass(w.category, LunarhdaWarning)]
    assert res.warnings and ours == list(res.warnings)


def test_filter_error_makes_a_warning_fatal():
    with warnings.catch_warnings():
        warnings.simplefilter("error", LunarhdaWarning)
        with pytest.raises(LunarhdaWarning, match="not resolved"):
            lunarhda.run_hda(_coarse_dem(), rng=0)


def test_no_warning_without_a_warning_in_the_result():
    rng = np.random.default_rng(5)
    dem = lunarhda.Dem(rng.normal(0.0, 0.002, (80, 80)), 0.2)    # fine grid: the rock map resolves 0.3 m
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        res = lunarhda.run_hda(dem, lunarhda.HdaConfig(noise="none"), rng=0)
    assert res.warnings == ()
    assert not [w for w in got if issubclass(w.category, LunarhdaWarning)]


def test_stages_are_logged_as_progress_is_told(caplog):
    told = []
    with caplog.at_level(logging.INFO, logger="lunarhda"), warnings.catch_warnings():
        warnings.simplefilter("ignore", LunarhdaWarning)
        lunarhda.run_hda(_coarse_dem(), rng=0, progress=lambda m, s: told.append(m))
    logged = [r.getMessage() for r in caplog.records if r.name == "lunarhda"]
    assert told and logged == told
    assert any(m.startswith("fitting smooth planes") for m in logged)
    assert all(hasattr(r, "seconds") for r in caplog.records if r.name == "lunarhda")


def test_the_library_adds_no_output_handler():
    log = logging.getLogger("lunarhda")
    assert all(isinstance(h, logging.NullHandler) for h in log.handlers)


def test_cli_prints_a_result_warning_once(tmp_path, capsys):
    from lunarhda.cli import main
    from lunarhda.io import write_geotiff

    write_geotiff(str(tmp_path / "dem.tif"), _coarse_dem())
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        code = main(["designate", str(tmp_path / "dem.tif"), "--out", str(tmp_path / "out"), "--no-figures"])
    err = capsys.readouterr().err
    assert code in (0, 3)
    lines = [ln for ln in err.splitlines() if "not resolved" in ln]
    assert len(lines) == 1 and lines[0].startswith("lunarhda: warning: ")
    assert not [w for w in got if issubclass(w.category, LunarhdaWarning)]
