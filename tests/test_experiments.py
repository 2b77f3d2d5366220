"""The experiment runner (`benchmarks/experiment.py`): named cells resolve to the `kstar benchmark` command
the chained shell scripts they replace ran."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUNNER = [sys.executable, str(ROOT / "benchmarks" / "experiment.py")]


def _settings(cmd: str) -> tuple[dict, dict]:
    """The options (last one wins) and the --set fields (last one wins) of a printed command."""
    words = cmd.split()[2:]
    opts, sets = {}, {}
    for flag, value in zip(words[::2], words[1::2], strict=True):
        if flag == "--set":
            k, v = value.split("=", 1)
            sets[k] = v
        else:
            opts[flag] = value
    return opts, sets


def test_an_experiment_with_its_chain_is_the_old_scripts_cell():
    out = subprocess.run(
        [*RUNNER, "rgbd_keypoint_readout", "outputs/x", "handover_item_easy", "100", "kstar", "--set", "lr=5e-4",
         "--dry-run"],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    opts, sets = _settings(out)
    assert opts == {
        "--tasks": "handover_item_easy", "--demos": "100", "--policies": "kstar", "--seeds": "1", "--config": "cpu",
        "--steps": "1000", "--checkpoint-every": "500", "--validate": "10", "--episodes": "100", "--workers": "1",
        "--ik-seed": "current", "--out": "outputs/x",
    }  # fmt: skip
    # rgbd_session10.sh -> rgbd_session9.sh -> rgbd_session8.sh, each later --set winning, then the caller's
    assert {k: float(v) if k in ("lr", "vit_keypoint_temperature") else v for k, v in sets.items()} == {
        "vit_keypoints": "32", "vit_keypoint_pixels": "true", "vit_keypoint_norm": "true",
        "vit_keypoint_temperature": 0.1, "aux_keypoints": "1.0", "aux_object_state": "0.5", "denoising_steps": "10",
        "lr": 5e-4, "vit_attention_dropout": "0.1", "keyframe_merge": "0.01", "keyframe_samples": "true",
        "keyframe_merge_start": "true",
    }  # fmt: skip


def test_an_unknown_experiment_is_one_line_naming_the_known_ones():
    r = subprocess.run([*RUNNER, "rgbd_nope", "o", "t", "1", "kstar", "--dry-run"], capture_output=True, text=True)
    assert r.returncode != 0
    assert r.stderr.strip() == (
        f"error: no experiment 'rgbd_nope' in {ROOT / 'benchmarks' / 'experiments'}; experiments: "
        "rgbd_keyframe_recipe, rgbd_keypoint_readout, rgbd_keypoints"
    )
