"""Synthesis and evaluation on a Ray cluster give what the local process pool gives, and a
stopped run completes there."""

from __future__ import annotations

import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import hide_package

from cornet.assets import TLESS_MODELS
from cornet.data.bop import BopDataset
from cornet.errors import CornetError
from cornet.eval.bop_results import HEADER, format_row
from cornet.eval.run import estimates_of, image_tasks, run_evaluation
from cornet.parallel import _check_reachable, run_tasks
from cornet.synth.dataset import SynthJob, synthesize
from cornet.synth.scene import SceneSettings


def test_ray_without_the_extra_names_it(monkeypatch):
    hide_package(monkeypatch, "ray")
    with pytest.raises(CornetError, match=r"cornet\[ray\]"):
        list(run_tasks(math.factorial, range(2), random.seed, (0,), ray="auto"))


def test_an_address_nobody_answers_is_refused_at_once():
    with pytest.raises(CornetError, match="nothing answers there"):
        _check_reachable("127.0.0.1:1")
    with pytest.raises(CornetError, match="not an address"):
        _check_reachable("head-node")


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray", reason="the optional extra cornet[ray]; make test installs it")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _files(root) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _job() -> SynthJob:
    settings = SceneSettings(
        objects=(26,), distractors=(19,), instances=(1, 1), distractor_instances=(1, 1),
        primitives=(0, 0), occlusion="none", label_corners=True,
    )  # fmt: skip
    return SynthJob(settings, images=4, seed=8, images_per_scene=2, split="test_primesense")


def test_tasks_give_the_same_results_here_in_a_pool_and_on_ray(local_ray):
    def results(**where):  # functions a Ray worker can import: the test module is not on its path
        return sorted(run_tasks(math.factorial, range(6), random.seed, (0,), **where))

    assert results(workers=1) == results(workers=2) == results(ray="auto") == [1, 1, 2, 6, 24, 120]


def test_a_dataset_made_on_ray_is_byte_identical_and_a_stopped_one_completes(local_ray, tmp_path):
    here, there = tmp_path / "pool", tmp_path / "ray"
    assert synthesize(here, _job(), TLESS_MODELS, workers=2, progress=False) == 4
    assert synthesize(there, _job(), TLESS_MODELS, ray="auto", progress=False) == 4
    assert _files(here) == _files(there)

    (there / "test_primesense" / "000001" / "scene_gt.json").unlink()  # a scene a stopped run left unfinished
    assert synthesize(there, _job(), TLESS_MODELS, ray="auto", progress=False) == 2
    assert _files(here) == _files(there)


def _csv_without_times(entries) -> list[list[str]]:
    """The rows of the BOP results CSV, less the time column."""
    time_column = list(HEADER).index("time")
    rows = [list(format_row(e)) for e in estimates_of(entries)]
    return [row[:time_column] + row[time_column + 1 :] for row in rows]


def test_an_evaluation_on_ray_gives_the_same_estimates_and_resumes(local_ray, tmp_path):
    data = tmp_path / "data"
    synthesize(data, _job(), TLESS_MODELS, workers=1, progress=False)
    dataset = BopDataset(data, "test_primesense")
    tasks = image_tasks(dataset, [(0, 26), (1, 26)], max_images=1)
    assert len(tasks) == 2
    here = run_evaluation(dataset, tasks, tmp_path / "pool", workers=1, progress=False)
    there = run_evaluation(dataset, tasks, tmp_path / "ray", ray="auto", progress=False)
    assert any(entry["estimates"] for entry in here)
    assert _csv_without_times(here) == _csv_without_times(there)

    log = tmp_path / "ray" / "estimates.jsonl"
    log.write_text(log.read_text().splitlines()[0] + "\n")  # stopped after one image
    resumed = run_evaluation(dataset, tasks, tmp_path / "ray", ray="auto", progress=False)
    assert _csv_without_times(resumed) == _csv_without_times(here)
    assert len(log.read_text().splitlines()) == 2


def _children(pid: int) -> set[int]:
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # ended while we looked
        if int(fields[1]) == pid:
            found.add(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has stopped; only its exit status waits to be read


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="reads processes from /proc (Linux)")
def test_a_pool_stopped_with_sigterm_stops_its_workers():
    # Two workers that would sleep ten minutes each; the parent is stopped as a scheduler stops a job.
    script = "import time; from cornet.parallel import run_tasks; list(run_tasks(time.sleep, [600, 600], None, (), 2))"
    parent = subprocess.Popen([sys.executable, "-c", script])
    try:
        deadline = time.monotonic() + 60
        while len(workers := _children(parent.pid)) < 3 and time.monotonic() < deadline:  # 2 workers, 1 tracker
            time.sleep(0.2)
        assert len(workers) >= 2, "the pool did not start"
        time.sleep(1.0)  # the tasks handed out
        parent.send_signal(signal.SIGTERM)
        assert parent.wait(timeout=30) == 128 + signal.SIGTERM
        deadline = time.monotonic() + 10
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(p) for p in workers)
    finally:
        parent.kill()
        for pid in _children(parent.pid):
            os.kill(pid, signal.SIGKILL)
