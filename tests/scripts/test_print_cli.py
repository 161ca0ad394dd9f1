"""`lerobot-uao print PATCH` end to end, through the console entry point's dispatcher."""

import json
import sys

import pytest
import trimesh
from fake_hub import serving
from pypdf import PdfReader

from lerobot_uao.cli import COMMANDS, main
from lerobot_uao.patch import Patch

FAST = ["--n_lat=12", "--dpi=100"]


def test_print_writes_the_model_the_wrap_and_the_manifest(tmp_path, capsys):
    src = Patch.random(seed=0, hw=(16, 32), radius_m=0.025).save(tmp_path / "patch")
    out = tmp_path / "out"
    argv = list(sys.argv)
    assert main(["print", str(src), f"--output_dir={out}", *FAST]) == 0
    assert sys.argv == argv
    printed = capsys.readouterr().out
    assert "sphere diameter 50 mm" in printed  # the patch's radius x 2
    manifest = json.loads((out / "print.json").read_text())
    assert manifest["diameter_mm"] == 50.0
    assert manifest["patch"]["provenance"]["source"] == "local"
    assert set(manifest["files"]) == {
        "sphere.glb", "sphere.obj", "sphere.mtl", "sphere.png", "sphere_obj.zip", "sphere.3mf",
        "wrap_a4.pdf", "wrap_letter.pdf", "preview.png",
    }  # fmt: skip
    for name in manifest["files"]:
        assert f"wrote {out / name}" in printed
    mesh = trimesh.load(out / "sphere.obj", process=False)
    assert mesh.bounds[1].max() == pytest.approx(25.0, rel=1e-3)  # mm
    assert [len(PdfReader(out / f"wrap_{p}.pdf").pages) for p in ("a4", "letter")] == [1, 1]


def test_print_at_a_chosen_diameter_and_formats(tmp_path, capsys):
    src = Patch.random(seed=1, hw=(8, 8)).save(tmp_path / "patch")
    out = tmp_path / "out"
    args = ["print", str(src), f"--output_dir={out}", "--diameter_mm=100", "--formats=[glb,pdf]"]
    assert main([*args, "--papers=[letter]", "--preview=false", "--n_gores=16", *FAST]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["print.json", "sphere.glb", "wrap_letter.pdf"]
    scene = trimesh.load(out / "sphere.glb")
    radius = max(abs(v) for g in scene.geometry.values() for v in g.bounds.ravel())
    assert radius == pytest.approx(0.05, rel=1e-3)  # metres in glTF
    page = PdfReader(out / "wrap_letter.pdf").pages[0]
    assert "Sphere diameter 100 mm, 16 gores, raster 100 dpi" in page.extract_text()


def test_print_from_the_hub(monkeypatch, tmp_path, capsys):
    with serving(monkeypatch, tmp_path) as hub:
        src = Patch.random(seed=2, hw=(8, 16)).save(tmp_path / "patch")
        assert main(["push", str(src), "uao-tests/print", "--preview=false"]) == 0
        sha = capsys.readouterr().out.split("commit ")[1].split()[0]
        out = tmp_path / "out"
        assert (
            main(["print", "uao-tests/print", f"--output_dir={out}", "--formats=[3mf]", "--preview=false"])
            == 0
        )
        assert f"patch uao-tests/print@{sha}" in capsys.readouterr().out
        provenance = json.loads((out / "print.json").read_text())["patch"]["provenance"]
        assert provenance["repo_id"] == "uao-tests/print" and provenance["revision"] == sha
        assert sha in hub.repos["uao-tests/print"].commits


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--diameter_mm=0"], "error: `diameter_mm` must be in (0, 1000] mm, got 0.0."),
        (["--diameter_mm=-3"], "error: `diameter_mm` must be in (0, 1000] mm, got -3.0."),
        (
            ["--formats=[stl]"],
            "error: `formats` has unknown ['stl']. Available: ['glb', 'obj', '3mf', 'pdf']",
        ),
        (["--papers=[a3]"], "error: `papers` has unknown ['a3']. Available: ['a4', 'letter']"),
        (
            ["--n_gores=3", "--formats=[pdf]", "--preview=false"],
            "error: `n_gores` must be an integer in [4, 72], got 3.",
        ),
        (["--diameter_mm=300", "--formats=[pdf]", "--preview=false"], "error: `diameter_mm`=300 makes gores"),
    ],
)
def test_bad_inputs_are_one_line(tmp_path, capsys, args, message):
    src = Patch.random(seed=0, hw=(4, 4)).save(tmp_path / "patch")
    assert main(["print", str(src), f"--output_dir={tmp_path / 'out'}", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(message) and "\n" not in err
    assert not (tmp_path / "out").exists()


def test_a_directory_that_is_not_a_patch_is_one_line(tmp_path, capsys):
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.txt").write_text("hello")
    assert main(["print", str(tmp_path / "notes")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "texture.safetensors: missing" in err and "\n" not in err
    assert main(["print"]) == 2
    assert capsys.readouterr().err.strip() == (
        "error: `patch.path` is required: lerobot-uao print PATCH (a patch directory or Hub repo id)."
    )
    assert "print" in COMMANDS
