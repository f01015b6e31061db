"""Tests for jamrl.manifest: entries are written, read and verified in one place."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from jamrl import manifest, zoo
from jamrl.errors import JamrlError


def entry(tmp_path: Path) -> Path:
    return manifest.write_entry(
        tmp_path / "tiny", {"w": torch.ones(3)}, {"kind": "victim", "env": "CartPole-v1"}
    )


def test_write_then_read_verifies_the_hash(tmp_path: Path) -> None:
    path = entry(tmp_path)
    meta = json.loads(path.read_text())
    assert (meta["name"], meta["weights"]) == ("tiny", "tiny.safetensors")
    e = manifest.read_entry(tmp_path / "tiny", "victim")
    assert torch.equal(e.torch_state()["w"], torch.ones(3))
    for spec in (tmp_path / "tiny.json", tmp_path / "tiny.safetensors", str(tmp_path / "tiny")):
        assert manifest.read_entry(spec, "victim").name == "tiny"


def test_numpy_weights_round_trip(tmp_path: Path) -> None:
    manifest.write_entry(tmp_path / "adv", {"theta": np.arange(4.0)}, {"kind": "adversary"})
    theta = manifest.read_entry(tmp_path / "adv", "adversary").numpy_state()["theta"]
    np.testing.assert_array_equal(theta, np.arange(4.0))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda m: m.pop("sha256"), "records no sha256"),
        (lambda m: m.update(sha256="0" * 64), "does not match the hash"),
        (lambda m: m.update(kind="adversary"), "is an adversary, not a victim"),
        (lambda m: m.update(weights="gone.safetensors"), "no weights file gone.safetensors"),
    ],
)
def test_a_bad_manifest_is_refused_naming_the_file(tmp_path: Path, edit, message) -> None:
    path = entry(tmp_path)
    meta = json.loads(path.read_text())
    edit(meta)
    path.write_text(json.dumps(meta))
    with pytest.raises(JamrlError, match=message):
        manifest.read_entry(path, "victim")


def test_a_truncated_manifest_names_its_file(tmp_path: Path) -> None:
    path = entry(tmp_path)
    path.write_text(path.read_text()[:20])
    with pytest.raises(JamrlError, match=r"tiny\.json: not a readable JSON manifest"):
        manifest.read_manifest(path, "victim")


def test_zoo_names_and_a_missing_entry(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(zoo, "ZOO_DIR", tmp_path)
    entry(tmp_path)
    manifest.write_entry(tmp_path / "adv", {"theta": np.zeros(2)}, {"kind": "adversary"})
    assert manifest.names() == ["adv", "tiny"]
    assert manifest.names("victim") == ["tiny"] and manifest.names("adversary") == ["adv"]
    with pytest.raises(JamrlError, match="no zoo victim 'nope'; the zoo's victims: tiny"):
        manifest.resolve("zoo:nope", "victim")
    with pytest.raises(JamrlError, match="not found; `jamrl train --out PREFIX` writes one"):
        manifest.resolve(tmp_path / "missing", "victim")


def test_check_writable_refuses_before_any_work(tmp_path: Path) -> None:
    manifest.check_writable(tmp_path / "new" / "deeper" / "entry")  # folders can be made
    (tmp_path / "file").write_text("x")
    with pytest.raises(JamrlError, match="is a file, not a folder"):
        manifest.check_writable(tmp_path / "file" / "entry")
