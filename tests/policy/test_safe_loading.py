"""Model files are data: a crafted pickle (whose unpickling would write a marker file) is
refused as the detector's weights, as the policy's weights and as an SB3 ``.zip``, and its
code never runs. No product module calls an unpickling loader."""

from __future__ import annotations

import hashlib
import io
import json
import pickle
import re
import zipfile
from pathlib import Path

import pytest
import torch

from taskctl.core.errors import ModelError
from taskctl.perception.detector import YoloDetector
from taskctl.policy.weights import load_policy
from tests.paths import ROOT

MODELS = ROOT / "taskctl" / "models"


class _Payload:
    """Unpickling this calls exec(), which writes the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (exec, (f"open({str(self.marker)!r}, 'w').write('code ran')",))


def _crafted(marker: Path) -> bytes:
    return pickle.dumps(_Payload(marker))


def test_the_payload_is_live(tmp_path: Path) -> None:
    """The crafted bytes really run code when unpickled (else the tests below prove nothing)."""
    marker = tmp_path / "marker"
    pickle.loads(_crafted(marker))
    assert marker.exists()


def _torch_pickle(marker: Path) -> bytes:
    buf = io.BytesIO()
    torch.save({"w": _Payload(marker)}, buf)  # torch's zip+pickle format
    return buf.getvalue()


@pytest.mark.parametrize("kind", ["pickle", "torch"])
def test_detector_refuses_pickled_weights(kind: str, tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    data = _crafted(marker) if kind == "pickle" else _torch_pickle(marker)
    d = tmp_path / "det"
    d.mkdir()
    (d / "weights.safetensors").write_bytes(data)
    manifest = json.loads((MODELS / "detector" / "manifest.json").read_text())
    manifest["sha256"] = hashlib.sha256(data).hexdigest()  # an attacker can match the checksum
    (d / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelError, match="not a valid safetensors file"):
        YoloDetector(d)
    assert not marker.exists()


@pytest.mark.parametrize("name", ["policy.safetensors", "policy.pkl", "policy.pt"])
def test_policy_refuses_pickled_weights(name: str, tmp_path: Path) -> None:
    marker = tmp_path / "marker"
    data = _torch_pickle(marker) if name.endswith(".pt") else _crafted(marker)
    d = tmp_path / "pol"
    d.mkdir()
    (d / name).write_bytes(data)
    manifest = json.loads((MODELS / "policies" / "ppo" / "manifest.json").read_text())
    manifest["weights"] = {**manifest["weights"], "file": name, "sha256": hashlib.sha256(data).hexdigest(),
                           "bytes": len(data)}  # an attacker can match the size as well
    (d / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelError, match="corrupt safetensors|not a .safetensors file"):
        load_policy(d)
    assert not marker.exists()


def test_sb3_zip_is_refused(tmp_path: Path) -> None:
    """An SB3 ``.zip`` (its ``data`` and ``policy.pth`` entries hold pickles) is refused by name."""
    marker = tmp_path / "marker"
    z = tmp_path / "ppo_model.zip"
    with zipfile.ZipFile(z, "w") as f:
        f.writestr("data", _crafted(marker))
        f.writestr("policy.pth", _torch_pickle(marker))
        f.writestr("_stable_baselines3_version", "2.9.2")
    with pytest.raises(ModelError, match="refusing to load a .zip file"):
        load_policy(z)
    # a .zip renamed into a policy folder as its weights is not safetensors either
    d = tmp_path / "pol"
    d.mkdir()
    data = z.read_bytes()
    (d / "policy.safetensors").write_bytes(data)
    manifest = json.loads((MODELS / "policies" / "ppo" / "manifest.json").read_text())
    manifest["weights"] = {**manifest["weights"], "sha256": hashlib.sha256(data).hexdigest()}
    (d / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelError):
        load_policy(d)
    assert not marker.exists()


_UNSAFE = re.compile(r"pickle\.loads?\(|torch\.load\((?![^)]*weights_only=True)|allow_pickle=True|"
                     r"(PPO|DQN|BaseAlgorithm)\.load\(|joblib\.load|dill\.load")


def test_no_product_code_unpickles() -> None:
    offenders = []
    for pkg in ("taskctl", "hw", "behaviors"):
        for path in (ROOT / pkg).rglob("*.py"):
            for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
                if _UNSAFE.search(line) and not line.lstrip().startswith("#"):
                    offenders.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not offenders, offenders
