"""usd_out.validate: the registered UsdValidation validators on our layers and on broken ones."""

from __future__ import annotations

from pxr import Sdf, Usd, UsdGeom

from usd_out.stage import Provenance, write_layer_stage
from usd_out.validate import validate_layer, validator_names


def test_validators_come_from_the_registry():
    """Run the core, UsdGeom and other registered validators, not the usdz-only ones."""
    names = validator_names()
    assert "usdValidation:StageMetadataChecker" in names and "usdGeomValidators:StageMetadataChecker" in names
    assert "usdUtilsValidators:UsdzPackageValidator" not in names
    assert "usdUtilsValidators:UsdzPackageValidator" in validator_names(usdz=True)


def test_our_layer_is_clean(tmp_path):
    """Return no problem for a layer written through write_layer_stage."""
    path = tmp_path / "markers.usdc"
    with write_layer_stage(path, Provenance(stage="test"), time_codes_per_second=100, start_time_code=1,
                           end_time_code=10) as stage:
        points = UsdGeom.Points.Define(stage, "/Take/Markers")
        points.CreatePointsAttr().Set([(0, 1, 0)], 1)
    assert validate_layer(path) == []


def test_broken_layers_are_reported(tmp_path):
    """Report missing upAxis / metersPerUnit / defaultPrim, and unreadable or missing files."""
    bare = tmp_path / "bare.usda"
    stage = Usd.Stage.CreateNew(str(bare))
    UsdGeom.Points.Define(stage, "/Take/Markers")
    stage.GetRootLayer().Save()
    problems = validate_layer(bare)
    joined = "\n".join(problems)
    assert "MissingDefaultPrim" in joined and "MissingUpAxisMetadata" in joined
    assert "MissingMetersPerUnitMetadata" in joined

    wrong_type = tmp_path / "wrong_type.usda"
    layer = Sdf.Layer.CreateNew(str(wrong_type))
    layer.ImportFromString(
        '#usda 1.0\n(\n defaultPrim = "Take"\n metersPerUnit = 1\n upAxis = "Y"\n)\n'
        'def Xform "Take" {\n def Points "Markers" {\n  double[] points = [1, 2]\n }\n}\n'
    )
    layer.Save()
    assert any("AttributeTypeMismatch" in p and "points" in p for p in validate_layer(wrong_type))

    garbage = tmp_path / "garbage.usdc"
    garbage.write_bytes(b"\x00\x01 not usd")
    assert validate_layer(garbage) and validate_layer(tmp_path / "absent.usdc")
