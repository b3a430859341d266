"""Multi-frame fusion."""
import numpy as np
import pytest

from lunarhda.footprint import Footprint
from lunarhda.fusion import DemAccumulator
from lunarhda.lidar import LidarConfig, scan
from lunarhda.pipeline import HdaConfig, run_hda
from lunarhda.planes import PlaneFitConfig
from lunarhda.terrain import table31_scenario


def test_variance_hand_computed():
    # two frames put z = 1 and z = 3 exactly on node (1, 1): mean 2, variance 1
    acc = DemAccumulator((0.0, 0.0), (3, 3), 1.0)
    acc.add(np.array([[1.0, 1.0, 1.0]] * 4))   # (16 points minimum is a pipeline rule, not here)
    acc.add(np.array([[1.0, 1.0, 3.0]] * 4))
    assert acc.dem().z_m[1, 1] == pytest.approx(2.0)
    assert acc.variance_m2()[1, 1] == pytest.approx(1.0)
    assert np.isnan(acc.dem().z_m[0, 0]) and acc.n_frames == 2


def test_fusing_frames_reduces_noise_and_updates_the_designation():
    sc = table31_scenario(0)
    lid = LidarConfig(range_sigma_m=0.05)
    acc = DemAccumulator((6.0, 6.0), (101, 101), lid.gsd_m)
    cfg = HdaConfig(planes=PlaneFitConfig(footprint=Footprint(5.0)))
    X, Y = np.meshgrid(acc.dem().x_m, acc.dem().y_m)
    inside = sc.safe_zone.contains(X, Y)
    errs, targets = [], []
    for k in range(4):
        f = scan(sc.dem, lid, rng=k)
        acc.add(f.points)
        res = run_hda(acc.dem(), cfg, rng=0)
        targets.append(res.designation)
        # roughness in the (flat) safe zone is mostly noise: it falls as frames accumulate
        errs.append(np.nanmean(res.planes.roughness_m[inside]))
    assert errs[-1] < 0.75 * errs[0]
    # a frame that cannot certify a site says so (P(safe) below the threshold); the fused map can
    assert all(d.ok or "P(safe)" in d.reason for d in targets)
    assert targets[-1].ok and sc.safe_zone.contains(targets[-1].x_m, targets[-1].y_m)
    assert np.nanmedian(acc.variance_m2()[inside]) > 0
