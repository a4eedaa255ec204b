"""``luvd bench label``'s workers: real ``luvd label`` processes sharing the sim rig's pairs."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
from luvd_clients.labeller import owner

from luvd.bench import BenchError
from luvd.bench.workers import Workers, camera_shots, measure_workers
from luvd.bus import Bus
from luvd.config import ZenohConfig, load_rig
from luvd.sim.harness import free_port


def test_the_shots_are_the_sim_rigs_own_cameras_and_exposures() -> None:
    rig = load_rig(None)
    shots = camera_shots(rig, seed=1)
    assert shots.keys() == rig.cameras.keys()
    for name, shot in shots.items():
        cam = rig.cameras[name]
        assert shot.std.shape == (cam.height, cam.width, 3)
        assert shot.uv_exposures == list(cam.uv_exposures) and len(shot.uv) == len(cam.uv_exposures)


async def test_one_and_two_workers_each_label_every_pair_once_and_two_share_them() -> None:
    # measure_workers raises unless every label comes from the pair's owner,
    # once; here the split must be exactly the rendezvous hash's.
    runs = await measure_workers([1, 2], 12)
    assert runs["1"]["labels_by_worker"] == {"bench-1w-0": 12}
    names = ["bench-2w-0", "bench-2w-1"]
    assert runs["2"]["labels_by_worker"] == Counter(owner(seq, names) for seq in range(1, 13))
    assert len(runs["2"]["labels_by_worker"]) == 2  # both had a share
    assert all(run["pairs_per_s"] > 0 for run in runs.values())


async def test_a_worker_that_dies_is_named_with_its_own_last_words(tmp_path: Path) -> None:
    (tmp_path / "rig.toml").write_text("[labels]\nhdr = 'not-a-fusion'\n")  # luvd label refuses it and exits
    side = ZenohConfig(listen=[f"tcp/127.0.0.1:{free_port()}"])
    async with Bus(side) as hub, Workers(tmp_path / "rig.toml", ["w1"], inbox=4) as workers:
        inbox = hub.subscribe("luv/nothing/**")
        with pytest.raises(BenchError, match=r"labeller worker w1 exited with code 2:\n--- w1 ---\n[\s\S]*labels\.hdr"):
            await workers.next(inbox, "nothing")
    assert all(proc.returncode is not None for proc in workers.procs.values())
