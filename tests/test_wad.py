"""WAD2/WAD3 files: round trips, the corpus wads, finding a map's wads, texture lookup."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from brushwork.errors import BrushworkError
from brushwork.formats.mapfile import read_map
from brushwork.formats.miptex import MipTexture, make_mips
from brushwork.formats.wad import TextureSet, find_wads, read_wad, write_wad
from brushwork.progress import Reporter

CORPUS = (Path(__file__).parents[1] / "../shared/corpus").resolve()


def corpus() -> Path:
    if not CORPUS.is_dir():
        pytest.skip("../shared/corpus not present")
    return CORPUS


def texture(name: str, width: int = 32, height: int = 16, seed: int = 0,
            palette: bytes | None = None) -> MipTexture:
    pixels = bytes((x * 7 + y * 3 + seed) % 256 for y in range(height) for x in range(width))
    return MipTexture(name, width, height, make_mips(width, height, pixels), palette)


def test_wad2_round_trip(tmp_path: Path) -> None:
    made = [texture("Brick1", 64, 32), texture("*water0", 16, 16, 5), texture("+0button")]
    path = tmp_path / "mine.wad"
    write_wad(path, made)
    assert path.read_bytes()[:4] == b"WAD2"
    back = read_wad(path)
    assert sorted(back) == ["*water0", "+0button", "brick1"]
    for t in made:
        got = back[t.name.lower()]
        assert got.name == t.name
        assert (got.width, got.height) == (t.width, t.height)
        assert got.mips == t.mips
        assert got.palette is None
    assert [p.name for p in tmp_path.iterdir()] == ["mine.wad"]  # no temp file left behind


def test_wad3_round_trip_keeps_palettes(tmp_path: Path) -> None:
    palette = bytes(range(256)) * 3
    made = [texture("{grate", 32, 32, 1, palette), texture("!water", 16, 32, 2, palette[::-1])]
    path = tmp_path / "hl.wad"
    write_wad(path, made, version=3)
    assert path.read_bytes()[:4] == b"WAD3"
    back = read_wad(path)
    assert back["{grate"].palette == palette
    assert back["!water"].palette == palette[::-1]
    assert back["!water"].mips == made[1].mips


def test_write_wad_replaces_and_refuses_bad_input(tmp_path: Path) -> None:
    path = tmp_path / "a.wad"
    write_wad(path, [texture("one")])
    write_wad(path, [texture("two")])
    assert list(read_wad(path)) == ["two"]
    with pytest.raises(BrushworkError):
        write_wad(path, [texture("a_name_longer_than_15")])
    with pytest.raises(BrushworkError):
        write_wad(path, [texture("nopal")], version=3)
    assert list(read_wad(path)) == ["two"]  # the failed writes left the old file alone


def test_other_and_compressed_lumps_are_skipped(tmp_path: Path) -> None:
    path = tmp_path / "mixed.wad"
    write_wad(path, [texture("keep"), texture("packed"), texture("pic")])
    data = bytearray(path.read_bytes())
    table = struct.unpack_from("<i", data, 8)[0]
    data[table + 32 + 13] = 1        # second lump: compressed
    data[table + 64 + 12] = 0x42     # third lump: a qpic
    path.write_bytes(bytes(data))
    assert list(read_wad(path)) == ["keep"]


def test_corrupt_wads_raise_naming_the_file(tmp_path: Path) -> None:
    good = tmp_path / "good.wad"
    write_wad(good, [texture("wall", 64, 64)])
    data = good.read_bytes()
    cases = {
        "short.wad": data[:6],
        "magic.wad": b"PACK" + data[4:],
        "cut.wad": data[:len(data) // 2],
    }
    table = struct.unpack_from("<i", data, 8)[0]
    lying = bytearray(data)
    struct.pack_into("<i", lying, table + 4, 10 ** 6)   # disksize far past the end
    cases["lying.wad"] = bytes(lying)
    for name, content in cases.items():
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(BrushworkError) as info:
            read_wad(path)
        assert info.value.path == str(path)
        assert str(path) in str(info.value)


# --- the corpus wads -----------------------------------------------------------------------

def test_corpus_wads_read() -> None:
    wads = corpus() / "wads"
    for path in sorted(wads.glob("*.wad")):
        textures = read_wad(path)
        assert textures, path.name
        for key, t in textures.items():
            assert key == key.lower()
            assert t.width > 0 and t.height > 0 and len(t.mips) == 4
            assert len(t.mips[0]) == t.width * t.height
    tech = read_wad(wads / "lq_tech.wad")
    assert len(tech) == 376
    assert (tech["_t_fence01"].width, tech["_t_fence01"].height) == (128, 128)
    assert "+0slipbot" in tech
    terra = read_wad(wads / "lq_terra.wad")
    assert (terra["asphalt"].width, terra["asphalt"].height) == (256, 128)
    fence = read_wad(wads / "fence.wad")
    assert list(fence) == ["{trigger"]


def test_corpus_wad3_has_palette() -> None:
    hl = read_wad(corpus() / "ericw-testmaps" / "deprecated" / "hlwad.wad")
    assert set(hl) == {"hltest", "!liquidtest"}
    assert all(t.palette is not None and len(t.palette) == 768 for t in hl.values())


def test_find_wads_for_d5_start() -> None:
    root = corpus()
    key = read_map(root / "d5_start.map").worldspawn.keys["wad"]
    found, warnings = find_wads(key, root, [root / "wads"])
    assert warnings == []
    assert [p.name for p in found] == ["lq_dev.wad", "lq_wood.wad", "lq_tech.wad",
                                       "lq_medieval.wad", "lq_liquidsky.wad", "lq_metal.wad",
                                       "lq_mayan.wad", "lq_greek.wad", "lq_flesh.wad"]
    assert all(p.is_file() for p in found)


def test_find_wads_rules(tmp_path: Path) -> None:
    maps = tmp_path / "maps"
    (maps / "gfx").mkdir(parents=True)
    shared = tmp_path / "shared"
    shared.mkdir()
    for p in (maps / "gfx" / "base.wad", maps / "Local.WAD", shared / "Tech.wad"):
        write_wad(p, [texture("x")])
    key = r"gfx\base.wad, C:\quake\id1\local.wad;../../texture-wads/tech.wad;;nowhere.wad"
    found, warnings = find_wads(key, maps, [tmp_path / "absent", shared])
    assert found == [maps / "gfx" / "base.wad", maps / "Local.WAD", shared / "Tech.wad"]
    assert len(warnings) == 1 and "nowhere.wad" in warnings[0]
    assert find_wads("", maps, []) == ([], [])


def test_texture_set_lookup(tmp_path: Path) -> None:
    first, second = tmp_path / "first.wad", tmp_path / "second.wad"
    write_wad(first, [texture("Brick", 32, 32, 1)])
    write_wad(second, [texture("brick", 64, 64, 2), texture("metal", 16, 16)])
    reporter = Reporter()
    textures = TextureSet([first, second], reporter)
    brick, found = textures.get("BRICK")
    assert found and brick.name == "BRICK" and brick.width == 32   # earlier wad wins
    metal, found = textures.get("Metal")
    assert found and metal.width == 16
    missing, found = textures.get("nosuch")
    assert not found and missing.name == "nosuch" and len(missing.mips) == 4
    textures.get("NOSUCH")
    assert len(reporter.warnings) == 1 and "nosuch" in reporter.warnings[0]


def test_texture_set_with_corpus_wads() -> None:
    root = corpus()
    key = read_map(root / "d5_start.map").worldspawn.keys["wad"]
    found, _ = find_wads(key, root, [root / "wads"])
    textures = TextureSet(found)
    faces = {f.texture for b in read_map(root / "d5_start.map").worldspawn.brushes
             for f in b.faces}
    hits = [name for name in faces if textures.get(name)[1]]
    assert len(hits) >= 0.9 * len(faces)
