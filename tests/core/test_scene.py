"""The scene description and its file: defaults with sources, strict validation, recording."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
import yaml

from piflog import transforms as tf
from piflog.errors import InputError
from piflog.model import BodyPerturbation, Pose
from piflog.scene import CratePivot, MarkerConfig, NoiseModel, SceneConfig, SceneGeometry
from piflog.sim.trial import believed_crate_pose


def piflog(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "piflog.cli.main", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={"CI": "true", "PATH": "/usr/bin:/bin", "PYTHONPATH": str(Path.cwd())},
        timeout=300,
    )


def test_default_scene_file_round_trips_with_a_source_for_every_number(tmp_path: Path) -> None:
    path = SceneConfig().write(tmp_path / "scene.yaml")
    text = path.read_text()
    assert SceneConfig.load(path) == SceneConfig()
    assert set(yaml.safe_load(text)) == {"geometry", "drive", "noise", "markers", "camera"}
    value_lines = [line for line in text.splitlines() if line.startswith("  ")]
    assert len(value_lines) == sum(len(part) for part in SceneConfig().to_dict().values())
    assert all("  # " in line for line in value_lines)  # each value has its source
    assert "crate_pivot: hole" in text


def test_scene_file_is_never_overwritten(tmp_path: Path) -> None:
    path = tmp_path / "scene.yaml"
    path.write_text("mine\n")
    r = piflog("scene", "-o", str(path))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "already exists" in r.stderr
    assert path.read_text() == "mine\n"


def test_keys_left_out_keep_their_defaults(tmp_path: Path) -> None:
    path = tmp_path / "wide.yaml"
    path.write_text("geometry:\n  hole_clearance_mm: 4\nnoise: {crate_pivot: crate}\n")
    scene = SceneConfig.load(path)
    assert scene.geometry.hole_clearance_mm == 4.0 and scene.noise.crate_pivot == "crate"
    assert scene.drive == SceneConfig().drive and scene.markers == SceneConfig().markers
    assert SceneConfig().differences(scene) == [
        "geometry.hole_clearance_mm: 1.8 -> 4.0",
        "noise.crate_pivot: 'hole' -> 'crate'",
    ]


BAD_SCENES = [
    ("geometry: {hole_clerance_mm: 2}", "geometry.hole_clerance_mm: unknown key (did you mean "
     "geometry.hole_clearance_mm?)"),
    ("noize: {}", "noize: unknown key (did you mean noise?)"),
    ("geometry: {hole_rows: 4.5}", "geometry.hole_rows: 4.5 is not an integer"),
    ("drive: {stiffness_n_per_m: stiff}", "drive.stiffness_n_per_m: 'stiff' is not a number"),
    ("camera: {eye_mm: [1, 2]}", "camera.eye_mm: [1, 2] is not a list of 3 numbers"),
    ("noise: {crate_pivot: centre}", "noise.crate_pivot: 'centre' is not 'hole' or 'crate'"),
    ("geometry: {hole_clearance_mm: -1}", "geometry.hole_clearance_mm: -1: the hole must be "
     "wider than the bottle"),
    ("geometry: {hole_pitch_mm: 60}", "geometry.hole_pitch_mm: 60 mm is not above the hole "
     "diameter 68.6 mm"),
    ("geometry: {target_col: 5}", "geometry.target_col: 5: the target hole is outside the crate"),
    ("geometry: {crate_mass_kg: -2}", "geometry.crate_mass_kg: -2 kg: a mass must be > 0"),
    ("noise: {crate_rot_sigma_deg: -3}", "noise.crate_rot_sigma_deg: -3: a standard deviation "
     "must be >= 0"),
    ("markers: {ids: {m1: 1, m_3: 3}}", "markers.ids.m_3: unknown marker role (did you mean"),
    ("markers: {size_m: 5}", "markers.size_m: 5 m: expected the black square's side in metres"),
    ("- a\n- list", "expected a mapping with geometry, drive, noise, markers, camera"),
    ("geometry: [1", "not valid YAML at line 1 ('geometry: [1'): this '[' is never closed"),
]  # fmt: skip


@pytest.mark.parametrize(("text", "message"), BAD_SCENES)
def test_scene_mistakes_name_the_key(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text + "\n")
    with pytest.raises(InputError) as err:
        SceneConfig.load(path)
    assert message in str(err.value) and str(path) in str(err.value)
    assert "\n" not in str(err.value)


#: (file text, the line the error names, its reason): the line that is broken, although
#: PyYAML notices most of these one line later (or at the end of the file)
BROKEN_YAML = [
    ("geometry:\n  hole_clearance_mm: [1.8\ndrive: {}\n", 2, "this '[' is never closed"),
    ("noise: {crate_pivot: crate\ncamera: {}\n", 1, "this '{' is never closed"),
    ("geometry:\n  hole_clearance_mm: '4\ndrive: {}\n", 2, "this quote is never closed"),
    ("geometry:\n  hole_clearance_mm 4\n  bottle_radius_mm: 30\n", 2, "a key without its ':'"),
    ("geometry:\n  hole_clearance_mm: 4\n   bottle_radius_mm: 30\n", 3, "check the indentation"),
    ("geometry:\n\thole_clearance_mm: 4\n", 2, "a tab; YAML indents with spaces only"),
    ("geometry:\n  hole_clearance_mm: 4\n- x\n", 3, "does not fit the indentation"),
]  # fmt: skip


@pytest.mark.parametrize(("text", "line", "reason"), BROKEN_YAML)
def test_yaml_errors_name_the_broken_line_and_why(
    tmp_path: Path, text: str, line: int, reason: str
) -> None:
    path = tmp_path / "broken.yaml"
    path.write_text(text)
    with pytest.raises(InputError) as err:
        SceneConfig.load(path)
    message = str(err.value)
    assert f"not valid YAML at line {line} " in message and reason in message, message
    broken = text.splitlines()[line - 1].strip()
    assert repr(broken) in message and "\n" not in message


def test_an_empty_scene_file_is_an_error_not_the_defaults(capsys, tmp_path: Path) -> None:
    from piflog.cli.main import main

    empty, comments, explicit = tmp_path / "empty.yaml", tmp_path / "c.yaml", tmp_path / "d.yaml"
    empty.write_text("")
    comments.write_text("# my lab\n\n")
    explicit.write_text("{}\n")  # asked for: the defaults
    for path, said in ((empty, "empty"), (comments, "holds only comments")):
        with pytest.raises(InputError, match=f"scene file {path}: {said}; expected a scene"):
            SceneConfig.load(path)
        capsys.readouterr()
        assert main(["scene", "--check", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("piflog: error: ") and err.count("\n") == 1, err
        out = tmp_path / "sweep"
        assert (
            main(["record", "sim", "--scene", str(path), "--grid", "x=0,phi=0", "-o", str(out)])
            == 2
        )
        assert not out.exists()
    assert SceneConfig.load(explicit) == SceneConfig()


def test_a_cut_scene_file_names_what_is_missing(tmp_path: Path) -> None:
    text = SceneConfig().to_yaml()
    lines = text.splitlines(keepends=True)
    cut = tmp_path / "cut.yaml"
    cut.write_text("".join(lines[:40]))  # `head -n 40`: the drive part half written
    with pytest.raises(InputError) as err:
        SceneConfig.load(cut)
    message = str(err.value)
    assert f"scene file {cut}: cut short: it ends at line 40" in message
    assert "missing: drive.force_limit_n, drive.torque_limit_nm" in message
    assert "# end of the piflog scene file" in message
    mid = tmp_path / "mid.yaml"  # cut inside a value: hole_clearance_mm: 1.8 -> 1.
    mid.write_text(text[: text.index("hole_clearance_mm: 1.8") + len("hole_clearance_mm: 1.")])
    with pytest.raises(InputError, match=r"cut short: .*missing: geometry\.hole_wall_mm"):
        SceneConfig.load(mid)
    broken = tmp_path / "broken.yaml"  # cut inside a key
    broken.write_text(text[: text.index("hole_wall_mm") + 6])
    with pytest.raises(InputError, match=r"not valid YAML at line 13 .*a key without its ':'"):
        SceneConfig.load(broken)
    # what is not cut passes: an edited file that keeps its end line, a file written before
    # the end line existed (every key there), a short file of one's own
    edited = tmp_path / "edited.yaml"
    edited.write_text("".join(line for line in lines if "hole_clearance_mm" not in line))
    assert SceneConfig.load(edited) == SceneConfig()
    old = tmp_path / "old.yaml"
    old.write_text(text.replace("# end of the piflog scene file\n", ""))
    assert SceneConfig.load(old) == SceneConfig()
    own = tmp_path / "own.yaml"
    own.write_text("geometry: {hole_clearance_mm: 3}\n")
    assert SceneConfig.load(own).geometry.hole_clearance_mm == 3


def test_scene_without_arguments_prints_the_default_scene(capsys) -> None:
    from piflog.cli.main import main

    capsys.readouterr()
    assert main(["scene"]) == 0
    out = capsys.readouterr().out
    assert out == SceneConfig().to_yaml()
    assert SceneConfig.from_text(out) == SceneConfig()


def test_scene_markers_writes_the_markers_file_record_real_reads(capsys, tmp_path: Path) -> None:
    from piflog.cli.main import main

    markers = tmp_path / "markers.yaml"
    assert main(["scene", "--markers", "-o", str(markers)]) == 0
    assert MarkerConfig.load(markers) == SceneConfig().markers  # M3 is the scene's 6 cm one
    text = markers.read_text()
    assert set(yaml.safe_load(text)) == {"dictionary", "size_m", "ids", "sizes_m"}
    assert all("  # " in line for line in text.splitlines() if not line.startswith("#"))
    capsys.readouterr()
    assert main(["scene", "--markers"]) == 0
    assert capsys.readouterr().out == text
    assert main(["scene", "--markers", "-o", str(markers)]) == 2  # never overwritten
    assert markers.read_text() == text
    assert main(["scene", "--markers", "--check", str(markers)]) == 2
    # a markers file cut short, or empty, is an error too
    cut = tmp_path / "cut.yaml"
    cut.write_text("".join(text.splitlines(keepends=True)[:4]))
    with pytest.raises(InputError, match=r"markers file .*cut short.*missing: size_m, ids"):
        MarkerConfig.load(cut)
    cut.write_text("")
    with pytest.raises(InputError, match=r"markers file .*: empty; expected dictionary"):
        MarkerConfig.load(cut)


def test_markers_from_a_scene_file_are_its_markers_section(tmp_path: Path) -> None:
    lab = tmp_path / "lab.yaml"
    lab.write_text("markers: {size_m: 0.04, ids: {m1: 7, m2: 8, m3: 9}}\ngeometry: {}\n")
    assert MarkerConfig.load(lab) == SceneConfig.load(lab).markers
    assert MarkerConfig.load(lab).ids == {"m1": 7, "m2": 8, "m3": 9}
    written = SceneConfig().write(tmp_path / "written.yaml")
    assert MarkerConfig.load(written) == SceneConfig().markers
    no_markers = tmp_path / "geometry.yaml"
    no_markers.write_text("geometry: {hole_clearance_mm: 3}\n")
    with pytest.raises(InputError, match=r"has no markers section; expected markers: \{dictionary"):
        MarkerConfig.load(no_markers)
    typo = tmp_path / "typo.yaml"  # a scene file's mistakes are named as --scene names them
    typo.write_text("markers: {size_m: 0.04}\nnoize: {}\n")
    with pytest.raises(InputError, match=r"scene file .*noize: unknown key \(did you mean noise"):
        MarkerConfig.load(typo)


def test_a_bad_scene_file_stops_record_sim_before_anything_is_written(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("geometry: {hole_pitch_mm: 60}\n")
    out = tmp_path / "sweep"
    r = piflog("record", "sim", "--scene", str(bad), "--grid", "x=0,phi=0", "-o", str(out))
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("piflog: error: ") and r.stderr.count("\n") == 1
    assert "hole_pitch_mm" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_markers_file_refuses_unknown_roles_and_sizes_in_centimetres(tmp_path: Path) -> None:
    path = tmp_path / "markers.yaml"
    path.write_text("dictionary: DICT_4X4_50\nsize_m: 0.05\nids: {m1: 1, m2: 2, m4: 3}\n")
    with pytest.raises(InputError, match=r"ids\.m4: unknown marker role"):
        MarkerConfig.load(path)
    path.write_text("dictionary: DICT_4X4_51\nids: {m1: 1}\n")
    with pytest.raises(InputError, match="did you mean DICT_4X4_50"):
        MarkerConfig.load(path)
    assert MarkerConfig(sizes_m={"m3": 0.04}).size_of(3) == 0.04


@pytest.mark.parametrize("pivot", ["hole", "crate"])
def test_crate_noise_turns_about_the_chosen_pivot(pivot: CratePivot) -> None:
    """A 3 deg yaw error: about the hole the believed hole stays put (only turned); about the
    crate origin, 187.5 mm away, the corner hole moves ~9.8 mm."""
    geom = SceneGeometry()
    crate = Pose((0.1, 0.2, 0.15))
    x, y, z = geom.target_hole_mm
    hole_in_crate = Pose((x * 1e-3, y * 1e-3, z * 1e-3))
    noise = BodyPerturbation(rot_axis="z", rot_deg=3.0)
    believed = believed_crate_pose(crate, hole_in_crate, noise, pivot)
    true_hole = tf.compose(crate, hole_in_crate).position_m
    believed_hole = tf.compose(believed, hole_in_crate).position_m
    moved_mm = math.dist(true_hole, believed_hole) * 1e3
    if pivot == "hole":
        assert moved_mm < 1e-9
    else:
        assert moved_mm == pytest.approx(187.5 * math.radians(3.0), rel=1e-3)
    turned = tf.compose(tf.inverse(crate), believed).quaternion_xyzw
    assert math.degrees(2 * math.acos(min(1.0, abs(turned[3])))) == pytest.approx(3.0)


def test_noise_default_is_the_papers_hole_frame() -> None:
    assert NoiseModel().crate_pivot == "hole"
    assert NoiseModel().to_dict()["crate_pivot"] == "hole"


def test_record_sim_runs_and_records_the_scene_file_and_resume_keeps_it(tmp_path: Path) -> None:
    from piflog.recording import open_dataset

    wide = tmp_path / "wide.yaml"
    wide.write_text("geometry:\n  hole_clearance_mm: 4.0\nnoise: {crate_pivot: crate}\n")
    out = tmp_path / "sweep"
    common = ["--grid", "x=5,phi=0|4", "--reps", "2", "--seed", "3", "--workers", "1"]
    r = piflog("record", "sim", "--scene", str(wide), *common, "-o", str(out))
    assert r.returncode == 0, r.stderr
    (session,) = open_dataset(out).sessions()
    assert SceneConfig.from_dict(session.scene) == SceneConfig.load(wide)  # write-read-record
    assert session.noise is not None and session.noise.crate_pivot == "crate"

    other = tmp_path / "other.yaml"
    SceneConfig().write(other)
    r = piflog("record", "sim", "--resume", "--scene", str(other), "-o", str(out))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "geometry.hole_clearance_mm: 4.0 -> 1.8" in r.stderr
    r = piflog("record", "sim", "--resume", "--scene", str(wide), "-o", str(out))
    assert r.returncode == 0 and "0 run now" in r.stdout, r.stderr


def test_a_wider_hole_succeeds_more_often_where_the_default_jams() -> None:
    """Issue 10's target: hole_clearance_mm 4.0 succeeds >= 0.15 more often than the default
    at x = 5, phi = 0 and 4 (60 trials each; measured +0.28 and +0.23)."""
    from piflog.model import Grid
    from piflog.sim.run_config import SweepConfig
    from piflog.sim.sweep import run_sweep

    def rates(scene: SceneConfig) -> dict[float, float]:
        rows: list[dict[str, Any]] = []
        config = SweepConfig.new(Grid.parse("x=5,phi=0|4"), reps=60, seed=4004, scene=scene)
        run_sweep(replace(config, record=False), None, workers=2, on_result=rows.append)
        return {
            phi: sum(r["success"] for r in rows if r["phi_deg"] == phi) / 60 for phi in (0.0, 4.0)
        }

    wide = rates(SceneConfig(geometry=replace(SceneGeometry(), hole_clearance_mm=4.0)))
    default = rates(SceneConfig())
    assert all(wide[phi] >= default[phi] + 0.15 for phi in (0.0, 4.0)), (wide, default)


def test_info_shows_each_sessions_scene(tmp_path: Path) -> None:
    import json

    scene = tmp_path / "crate.yaml"
    scene.write_text("noise: {crate_pivot: crate}\n")
    out = tmp_path / "sweep"
    r = piflog("record", "sim", "--scene", str(scene), "--grid", "x=0,phi=0", "--reps", "1",
               "--workers", "1", "-o", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    r = piflog("info", str(out), "--json")
    assert r.returncode == 0, r.stderr
    (session,) = json.loads(r.stdout)["sessions"]
    assert session["scene"]["noise"]["crate_pivot"] == "crate"
    assert SceneConfig.from_dict(session["scene"]) == SceneConfig.load(scene)
    r = piflog("info", str(out))
    assert "noise crate 3.5 mm / 3° about the crate" in r.stdout, r.stdout
