"""Synthesis and evaluation on a Ray cluster give what the local process pool gives, and a
stopped run completes there."""

from __future__ import annotations

import math
import random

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
