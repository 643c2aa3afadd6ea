"""usd_out.stage: layer metadata, atomic writes, provenance and up-to-date checks."""

from __future__ import annotations

import pytest
from pxr import Sdf, Usd, UsdGeom

from pipeline import __version__
from pipeline.core.config import IngestConfig, MarkersConfig
from usd_out.stage import Provenance, file_hash, is_up_to_date, read_provenance, write_layer_stage


def _provenance(**ingest) -> Provenance:
    return Provenance.for_config(
        "ingest", {"ingest": IngestConfig(**ingest), "markers": MarkersConfig()}, input_hash="0123abcd"
    )


def _write(path, provenance=None, **kwargs):
    options = dict(time_codes_per_second=120.0, start_time_code=306.0, end_time_code=611.0) | kwargs
    with write_layer_stage(path, provenance or _provenance(), **options) as stage:
        UsdGeom.Points.Define(stage, "/Take/Markers")
    return path


@pytest.mark.parametrize("suffix", [".usdc", ".usda"])
def test_metadata_is_set_explicitly(tmp_path, suffix):
    """Author upAxis Y, metersPerUnit 1, rates, time range and defaultPrim, in the suffix's format."""
    path = _write(tmp_path / f"markers{suffix}", frames_per_second=30.0)
    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    for key, value in (("upAxis", "Y"), ("metersPerUnit", 1.0), ("timeCodesPerSecond", 120.0),
                       ("framesPerSecond", 30.0), ("startTimeCode", 306.0), ("endTimeCode", 611.0),
                       ("defaultPrim", "Take")):
        assert layer.pseudoRoot.GetInfo(key) == value, key
    assert layer.pseudoRoot.HasInfo("upAxis") and layer.pseudoRoot.HasInfo("metersPerUnit")
    head = path.read_bytes()[:8]
    assert head == (b"PXR-USDC" if suffix == ".usdc" else b"#usda 1.")
    stage = Usd.Stage.Open(layer)
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/Take")


def test_write_is_atomic(tmp_path):
    """Leave nothing (and no temporary file) when the writer fails; keep an older file intact."""
    path = tmp_path / "markers.usdc"
    with pytest.raises(RuntimeError):
        with write_layer_stage(path, _provenance(), time_codes_per_second=100, start_time_code=1,
                               end_time_code=2) as stage:
            UsdGeom.Points.Define(stage, "/Take/Markers")
            raise RuntimeError("writer failed half way")
    assert list(tmp_path.iterdir()) == []
    _write(path)
    before = path.read_bytes()
    with pytest.raises(RuntimeError):
        with write_layer_stage(path, _provenance(), time_codes_per_second=50, start_time_code=1,
                               end_time_code=2):
            raise RuntimeError("second writer failed")
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["markers.usdc"]


def test_provenance_round_trip(tmp_path):
    """Read back the version, stage, config sections and input hash from customLayerData."""
    provenance = _provenance(frames="10:20", rate_out=60.0)
    path = _write(tmp_path / "markers.usdc", provenance)
    found = read_provenance(path)
    assert found.version == __version__ and found.stage == "ingest" and found.input_hash == "0123abcd"
    assert found.config["ingest"]["frames"] == "10:20" and found.config["ingest"]["rate_out"] == 60.0
    assert found.config["markers"]["min_detect_share"] == 0.5
    assert found.config_hash == provenance.config_hash
    data = Sdf.Layer.OpenAsAnonymous(str(path)).customLayerData["pipeline"]
    assert data["configHash"] == provenance.config_hash and data["stage"] == "ingest"


def test_up_to_date_checks(tmp_path):
    """Report a layer current only for the same version, stage, config and inputs."""
    provenance = _provenance()
    path = _write(tmp_path / "markers.usdc", provenance)
    assert is_up_to_date(path, provenance)
    assert not is_up_to_date(path, _provenance(up="z"))
    assert not is_up_to_date(path, Provenance(stage="ingest", config=provenance.config, input_hash="other"))
    assert not is_up_to_date(path, Provenance(stage="solve", config=provenance.config, input_hash="0123abcd"))
    assert not is_up_to_date(path, Provenance(stage="ingest", config=provenance.config, input_hash="0123abcd",
                                              version="0.0.1"))
    assert read_provenance(tmp_path / "missing.usdc") is None
    junk = tmp_path / "junk.usdc"
    junk.write_bytes(b"not a layer at all")
    assert read_provenance(junk) is None and not is_up_to_date(junk, provenance)


def test_file_hash_follows_content(tmp_path):
    """Hash file contents: equal for equal bytes, different after one changed byte."""
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    a.write_bytes(b"x" * 3_000_000)
    b.write_bytes(b"x" * 3_000_000)
    assert file_hash(a) == file_hash(b)
    b.write_bytes(b"x" * 2_999_999 + b"y")
    assert file_hash(a) != file_hash(b) and len(file_hash(a)) == 16
