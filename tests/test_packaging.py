"""The core installs and runs without the optional extras; a missing extra is named."""
import json
import os
import subprocess
import sys

import numpy as np

OPTIONAL = ["matplotlib", "dask", "distributed", "pyarrow", "laspy", "lazrs", "rosbags", "PIL", "yaml",
            "xarray", "rioxarray", "psutil"]

RUN = ("import sys\n"
       "for m in {mods!r}: sys.modules[m] = None   # as if not installed\n"
       "from lunarhda.cli import console_main\n"
       "sys.argv = ['lunarhda'] + sys.argv[1:]\n"
       "console_main()\n")


def _run(args, cwd):
    return subprocess.run([sys.executable, "-c", RUN.format(mods=OPTIONAL), *map(str, args)],
                          capture_output=True, text=True, cwd=cwd)


def test_designate_a_npy_without_any_extra(tmp_path):
    rng = np.random.default_rng(0)
    np.save(tmp_path / "c.npy", np.column_stack([rng.uniform(0, 30, 3000), rng.uniform(0, 30, 3000),
                                                 rng.normal(0, 0.01, 3000)]))
    r = _run(["designate", tmp_path / "c.npy", "--out", tmp_path / "o"], tmp_path)
    assert r.returncode == 0, r.stderr
    # figures were asked for (the default) and cannot be drawn: said, not silent (beside the
    # detection-limit warning of this sparse cloud, issue 14)
    # (and the note that a cloud without a CRS is taken as metres, issue 26)
    assert [w for w in r.stderr.strip().splitlines() if "detection limit" not in w
            and not w.startswith("lunarhda: note: ")] == [
        "lunarhda: warning: figures skipped: matplotlib is not installed (pip install 'lunarhda[plot]')"]
    rec = json.loads((tmp_path / "o" / "result.json").read_text())
    assert rec["status"] == "ok" and "cost_integrated.tif" in rec["files"]
    assert any("figures skipped" in w for w in rec["warnings"])


def test_a_missing_extra_is_named(tmp_path):
    data = os.path.join(os.path.dirname(__file__), "..", "data")
    cases = [(["designate", os.path.join(data, "earth", "autzen_trim.laz"), "--out", tmp_path / "a"], "lunarhda[las]"),
             (["montecarlo", "--terrain", "steep", "--runs", "1", "--out", tmp_path / "m"], "lunarhda[campaign]"),
             (["experiment", "--out", tmp_path / "e"], "lunarhda[plot]")]
    for argv, extra in cases:
        r = _run(argv, tmp_path)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 1 and len(lines) == 1 and extra in lines[0], (argv, r.stderr)
    assert sorted(os.listdir(tmp_path)) == []
