"""`assetmap assets build | list | sheet | import`."""

from __future__ import annotations

import json

import trimesh
from PIL import Image

from assetmap.assets.library import AssetLibrary
from assetmap.cli import main


def test_build_list_sheet(tmp_path, capsys):
    out = tmp_path / "lib"
    assert main(["assets", "build", "--out", str(out), "--seed", "2"]) == 0
    lib = AssetLibrary.load(out)
    assert len(lib) >= 58 and json.loads((out / "catalog.json").read_text())["generator"]["seed"] == 2
    assert main(["assets", "list", str(out), "--category", "door"]) == 0
    err = capsys.readouterr().err
    assert "door_00" in err and "phone_booth" in err and "office_chair" not in err
    assert main(["assets", "sheet", str(out), "--out", str(tmp_path / "s.png"), "--columns", "20",
                 "--cell-px", "48"]) == 0
    w, h = Image.open(tmp_path / "s.png").size
    assert w == 20 * 48 and h == ((len(lib) + 19) // 20) * (48 + 34)


def test_import_file_and_errors(tmp_path, capsys):
    cm = tmp_path / "big_table.ply"
    trimesh.creation.box([120.0, 80.0, 75.0]).export(cm)
    lib = tmp_path / "mine"
    assert main(["assets", "import", str(cm), "--library", str(lib), "--category", "table"]) == 2
    assert "big_table.ply" in capsys.readouterr().err
    assert main(["assets", "import", str(cm), "--library", str(lib), "--category", "table", "--scale", "0.01",
                 "--label", "meeting table", "--asset-id", "my_table"]) == 0
    a = AssetLibrary.load(lib)["my_table"]
    assert a.label == "meeting table" and abs(a.extents[2] - 0.75) < 1e-6
    assert main(["assets", "import", str(cm), "--library", str(lib)]) == 2  # no category
    assert main(["assets", "list", str(tmp_path / "nowhere")]) == 2
    assert "nowhere" in capsys.readouterr().err
