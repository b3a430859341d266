"""The experiments behind ``lunarhda.report.CAUSES`` (issue 27): the thesis's algorithm
(margin none, no P(safe)) on the five thesis terrains with one thing changed from
``lunarhda montecarlo --all --runs 50`` (noise seed 0, terrain seed 0, range sigma 0.02 m).

    PYTHONPATH=src python docs/montecarlo/experiments.py NAME     # NAME: one of EXPERIMENTS

writes /tmp/exp_NAME/ (a campaign) and /tmp/exp_NAME.json (per terrain and strategy: in-zone
rate and Wilson interval, RMSE and bootstrap interval, mean roughness and slope).

Found (2026-12-22, 2 workers on the shared 2-core machine; wall time in brackets):

- ``noise0`` (range sigma 0; 74 s): ``ls`` lands in the zone in 50 of 50 runs on every terrain and
  ``ls+dtnr`` on lunar-smooth too (RMSE 38.8 -> 7.4 m and 23.1 -> 6.6 m there); the mean roughness
  moves by at most 0.003 m and the slope by less than 0.1 deg; the other RMSEs by at most 0.4 m.
- ``tseed1`` (terrain_seed 1: the generator's rocks, craters and texture; 57 s): roughness within
  0.002 m, slope within 1.1 deg (rough); ``ls+dtnr`` on lunar-smooth 76 -> 0 % in the zone and on
  lunar-rough 100 -> 66 %; RMSE of ``ls+dtns`` on lunar-smooth 1.0 -> 5.8 m, on rough 2.2 -> 1.0 m.
- ``seed1x150`` (noise seed 1, 150 runs; 138 s): ``ls`` 83 [77-88] (steep), 88 [82-92] (rough),
  80 [73-86] (lunar-steep), 79 [72-85] (lunar-rough), 21 [16-29] % (lunar-smooth); ``ls+dtnr`` on
  lunar-smooth 84 [77-89] %; RMSE of ``ls+dtns`` on lunar-smooth 4.7 [1.1-7.4] m; the other
  distance-based RMSEs within 0.4 m of the seed-0 campaign's.
"""
import json
import sys
import time

from lunarhda.hazards import THESIS_STRATEGIES
from lunarhda.lidar import LidarConfig
from lunarhda.montecarlo import CampaignConfig, TerrainSpec, run_campaign
from lunarhda.pipeline import HdaConfig
from lunarhda.scenarios import SCENARIOS


def thesis_campaign(runs=50, seed=0, terrain_seed=0, range_sigma_m=0.02) -> CampaignConfig:
    """The thesis's algorithm alone (``--margins none --noise none``) on the thesis terrains."""
    return CampaignConfig(tuple(TerrainSpec(t) for t in SCENARIOS), runs=runs, strategies=THESIS_STRATEGIES,
                          seed=seed, terrain_seed=terrain_seed, margins=("none",),
                          hda=HdaConfig(noise="none", min_psafe=None),
                          lidar=LidarConfig(range_sigma_m=range_sigma_m))


EXPERIMENTS = {"noise0": dict(range_sigma_m=0.0), "tseed1": dict(terrain_seed=1),
               "seed1x150": dict(seed=1, runs=150)}

if __name__ == "__main__":
    name = sys.argv[1]
    t0 = time.time()
    s = run_campaign(thesis_campaign(**EXPERIMENTS[name]), f"/tmp/exp_{name}", workers=2, progress=False)
    out = {t: {k: {"p": v["safe_probability"], "ci": v["safe_probability_ci95"], "rmse": v["rmse_m"],
                   "rmse_ci": v["rmse_m_ci95"], "rough": v["mean_roughness_m"], "slope": v["mean_slope_deg"],
                   "true": v["true_safe_rate"]} for k, v in by.items()} for t, by in s.items()}
    with open(f"/tmp/exp_{name}.json", "w") as fh:
        json.dump(out, fh, indent=1)
    print(name, f"{time.time() - t0:.0f} s")
