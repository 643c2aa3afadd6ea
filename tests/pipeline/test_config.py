"""pipeline.toml loading, validation and overrides."""

import dataclasses
import json
import subprocess
import sys
import tomllib

import pytest

from pipeline.core.config import REPO_CONFIG_PATH, Config, load_config, parse_override, section_hash
from pipeline.core.errors import InputError


def test_repository_toml_documents_every_default():
    """Keep pipeline.toml and the dataclass defaults identical, every key commented."""
    assert load_config(REPO_CONFIG_PATH) == Config()
    data = tomllib.loads(REPO_CONFIG_PATH.read_text())
    assert data == Config().to_dict()
    lines = REPO_CONFIG_PATH.read_text().splitlines()
    for i, line in enumerate(lines):
        if "=" in line and not line.lstrip().startswith("#"):
            assert lines[i - 1].lstrip().startswith("#"), f"pipeline.toml line {i + 1} has no comment: {line}"


def test_partial_file_and_overrides(tmp_path):
    """Apply a partial user file, then --set overrides on top."""
    path = tmp_path / "mine.toml"
    path.write_text('[solve]\nrefine_steps = 5\n[ingest]\nup = "z"\n')
    config = load_config(path, ["solve.batch_size=64", "ingest.rate_out=60", "retarget.rigs=['anny']"])
    assert config.solve.refine_steps == 5 and config.solve.batch_size == 64
    assert config.ingest.up == "z" and config.ingest.rate_out == 60.0
    assert config.retarget.rigs == ["anny"]
    assert config.body == Config().body


@pytest.mark.parametrize("text, match", [
    ("[solve]\nrefin_steps = 3\n", "solve.refin_steps.*valid keys of \\[solve\\]: .*refine_steps"),
    ("[solver]\nx = 1\n", "unknown section \\[solver\\]"),
    ("[solve]\nbatch_size = 'big'\n", "solve.batch_size"),
    ("[ingest]\nzero_is_missing = 1\n", "ingest.zero_is_missing"),
    ("[retarget]\nrigs = 'anny'\n", "retarget.rigs"),
    ("[solve\n", "not valid TOML"),
])
def test_bad_files_are_rejected(tmp_path, text, match):
    """Reject unknown keys/sections and wrong types, naming the key and the valid keys."""
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=match):
        load_config(path)


@pytest.mark.parametrize("override, match", [
    ("solve.nope=1", "solve.nope"), ("nosection.key=1", "nosection"), ("solve", "section.key=value"),
    ("solve.batch_size=true", "solve.batch_size"),
])
def test_bad_overrides(override, match):
    """Reject malformed or unknown --set overrides."""
    with pytest.raises(InputError, match=match):
        load_config(None, [override])


def test_parse_override_literals():
    """Parse TOML literals, falling back to bare strings."""
    assert parse_override("solve.refine_steps=4") == ("solve", "refine_steps", 4)
    assert parse_override("body.model=/data/SMPL_NEUTRAL.npz") == ("body", "model", "/data/SMPL_NEUTRAL.npz")
    assert parse_override("ingest.zero_is_missing=false")[2] is False


def test_section_hash_tracks_values():
    """Change the hash exactly when a value changes."""
    config = Config()
    assert section_hash(config.solve) == section_hash(Config().solve)
    assert section_hash(config.solve) != section_hash(config.replace("solve", refine_steps=9).solve)
    with pytest.raises(InputError):
        config.replace("solve", refine_steps="many")
    assert dataclasses.is_dataclass(config.solve)


@pytest.mark.parametrize("args, needle", [
    (["--set", "solve.nope=1"], "solve.nope"),
    (["--set", "solve.batch_size=x y"], "solve.batch_size"),
    (["--config", "/nonexistent/pipeline.toml"], "/nonexistent/pipeline.toml"),
])
def test_cli_config_errors_exit_2(args, needle):
    """Exit 2 with one line naming the key or file."""
    proc = subprocess.run([sys.executable, "-m", "pipeline", "info", *args], capture_output=True, text=True)
    assert proc.returncode == 2
    assert needle in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_cli_info_json():
    """`pipeline info --json` reports 24 joints, 10 shape components and the four marker sets."""
    proc = subprocess.run([sys.executable, "-m", "pipeline", "info", "--json"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["body_model"]["joints"] == 24 and info["body_model"]["shape_components"] == 10
    assert set(info["marker_sets"]) == {"cmu41", "pig39", "mosh", "superset"}
