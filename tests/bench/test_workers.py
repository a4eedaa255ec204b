"""``luvd bench label``'s workers: real ``luvd label`` processes sharing the sim rig's pairs."""

from __future__ import annotations

from luvd.bench.workers import camera_shots, measure_workers
from luvd.config import load_rig


def test_the_shots_are_the_sim_rigs_own_cameras_and_exposures() -> None:
    rig = load_rig(None)
    shots = camera_shots(rig, seed=1)
    assert shots.keys() == rig.cameras.keys()
    for name, shot in shots.items():
        cam = rig.cameras[name]
        assert shot.std.shape == (cam.height, cam.width, 3)
        assert shot.uv_exposures == list(cam.uv_exposures) and len(shot.uv) == len(cam.uv_exposures)


async def test_one_and_two_workers_each_label_every_pair_once_and_two_share_them() -> None:
    runs = await measure_workers([1, 2], 12)
    assert runs["1"]["labels_by_worker"] == {"bench-1w-0": 12}
    shared = runs["2"]["labels_by_worker"]
    assert set(shared) == {"bench-2w-0", "bench-2w-1"} and sum(shared.values()) == 12
    assert all(run["pairs_per_s"] > 0 for run in runs.values())
