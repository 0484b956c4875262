"""The command line: help for every command, outputs, and clear errors on bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from cornet.assets import tless_model_path
from cornet.cli import build_parser, main
from cornet.io import write_image

COMMANDS = ["corners", "info", "synth", "train", "detect", "estimate", "eval", "demo"]


def test_every_command_has_help(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    assert all(command in text for command in COMMANDS)
    for command in COMMANDS:
        with pytest.raises(SystemExit):
            main([command, "--help"])
        assert "usage: cornet " + command in capsys.readouterr().out


def test_corners_command_writes_json_and_picture(tmp_path, capsys):
    out, picture = tmp_path / "c.json", tmp_path / "c.png"
    assert main(["corners", str(tless_model_path(19)), "--out", str(out), "--image", str(picture)]) == 0
    data = json.loads(out.read_text())
    assert data["format"] == "cornet-corners/1" and len(data["corners"]) > 8
    assert picture.stat().st_size > 10000
    assert "corners" in capsys.readouterr().out


def test_info_command_writes_models_info(tmp_path):
    out = tmp_path / "models_info.json"
    assert main(["info", str(tless_model_path(19)), "--out", str(out)]) == 0
    entry = json.loads(out.read_text())["19"]
    assert entry["diameter"] == pytest.approx(89.07, abs=0.05) and len(entry["symmetries_discrete"]) == 1


def test_bad_inputs_give_an_error_message_and_status_2(tmp_path, capsys):
    assert main(["corners", str(tmp_path / "missing.ply")]) == 2
    assert "missing.ply: no such file" in capsys.readouterr().err
    metres = tmp_path / "part.stl"
    trimesh.creation.box(extents=(0.05, 0.04, 0.03)).export(metres)
    assert main(["corners", str(metres)]) == 2
    assert "--scale 1000" in capsys.readouterr().err
    image = tmp_path / "image.png"
    write_image(image, np.zeros((240, 320, 3), np.uint8))
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps({"cam_K": [500, 0, 700, 0, 500, 120, 0, 0, 1]}))
    code = main(["estimate", "--model", str(tless_model_path(26)), "--image", str(image), "--camera", str(camera)])
    assert code == 2 and "do not fit this image" in capsys.readouterr().err
    camera.write_text("{not json")
    code = main(["estimate", "--model", str(tless_model_path(26)), "--image", str(image), "--camera", str(camera)])
    assert code == 2 and "not valid JSON" in capsys.readouterr().err
    assert main(["eval", "--dataset", str(tmp_path / "nothing")]) == 2
    assert "no such dataset folder" in capsys.readouterr().err
    assert main(["train", "--eval-only"]) == 2
    assert "--val" in capsys.readouterr().err


def test_parser_knows_the_synth_options():
    args = build_parser().parse_args(["synth", "--out", "x", "--objects", "7,8", "--instances", "2,4"])
    assert args.objects == (7, 8) and args.instances == (2, 4)
    with pytest.raises(SystemExit):
        build_parser().parse_args(["synth", "--out", "x", "--objects", "7,a"])
