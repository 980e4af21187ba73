"""What engines check when they load a level, on small levels written here: animated
texture sequences must be whole and spelt alike (Quakespasm stops with "Missing frame N of
+Nname" or "Bad animating texture" otherwise), with stand-ins where no wad has a frame."""

from __future__ import annotations

from pathlib import Path

from brushwork.bsp.compile import compile_map
from brushwork.formats.bspfile import read_bsp
from brushwork.formats.mapbuild import box, hollow, level
from brushwork.formats.miptex import MipTexture, make_mips
from brushwork.formats.wad import write_wad
from brushwork.progress import Reporter

START = {"classname": "info_player_start", "origin": "64 128 32"}


def _compile(tmp_path: Path, textures: list[str], wad: list[MipTexture] | None = None):
    world = hollow(0, 0, 0, 256, 256, 128, "wall")
    for i, tex in enumerate(textures):
        world.append(box(32 + 40 * i, 200, 0, 64 + 40 * i, 232, 32, tex))
    worldspawn = {}
    if wad is not None:
        write_wad(tmp_path / "anim.wad", wad)
        worldspawn["wad"] = "anim.wad"
    src = tmp_path / "lvl.map"
    src.write_text(level(world, [START], worldspawn=worldspawn))
    reporter = Reporter()
    result = compile_map(src, noclip=True, reporter=reporter, wadpath=[tmp_path])
    bsp = read_bsp(result.bsp_path)
    return {t.name: t for t in bsp.textures if t is not None}, reporter.warnings


def _sequence_as_the_engine_reads_it(textures: dict[str, MipTexture], name: str):
    """The frames an engine links for `name`: same characters after the frame letter
    (compared exactly), the letter in either case; None where the engine would stop."""
    base = name[2:]
    digits, alts = {}, {}
    for t in textures.values():
        if t.name.startswith("+") and t.name[2:] == base:
            c = t.name[1].upper()
            if c.isdigit():
                digits[int(c)] = t
            elif "A" <= c <= "J":
                alts[ord(c) - ord("A")] = t
            else:
                return None
    for frames in (digits, alts):
        if frames and sorted(frames) != list(range(max(frames) + 1)):
            return None
    return digits, alts


def test_a_sequence_named_from_its_last_frame_is_made_whole(tmp_path):
    textures, warnings = _compile(tmp_path, ["+3BUTN"])
    seq = _sequence_as_the_engine_reads_it(textures, "+3BUTN")
    assert seq is not None
    digits, _ = seq
    assert sorted(digits) == [0, 1, 2, 3]
    assert {(t.width, t.height) for t in digits.values()} == {(64, 64)}
    # the added frames keep the spelling the level uses: the engine compares it exactly
    assert {"+0BUTN", "+1BUTN", "+2BUTN", "+3BUTN"} <= set(textures)
    line = next(w for w in warnings if w.startswith("animated texture +0BUTN"))
    for frame in ("+0BUTN", "+1BUTN", "+2BUTN", "+3BUTN"):
        assert frame in line


def test_frames_spelt_differently_become_one_sequence(tmp_path):
    textures, _ = _compile(tmp_path, ["+1Slime", "+aSLIME", "+0slime"])
    seq = _sequence_as_the_engine_reads_it(textures, "+0Slime")
    assert seq is not None
    digits, alts = seq
    assert sorted(digits) == [0, 1] and sorted(alts) == [0]
    assert not any(t.name[2:] != "Slime" for t in textures.values() if t.name[0] == "+")


def test_a_wad_missing_a_frame_gets_a_stand_in_of_the_frames_size(tmp_path):
    pixels = bytes(range(256)) * 8  # 32 x 64
    wad = [MipTexture(name, 32, 64, make_mips(32, 64, pixels)) for name in ("+0lamp", "+2lamp")]
    textures, warnings = _compile(tmp_path, ["+0lamp"], wad)
    seq = _sequence_as_the_engine_reads_it(textures, "+0lamp")
    assert seq is not None
    digits, _ = seq
    assert sorted(digits) == [0, 1, 2]
    assert {(t.width, t.height) for t in digits.values()} == {(32, 64)}
    assert digits[0].mips[0] == pixels and digits[2].mips[0] == pixels
    line = next(w for w in warnings if w.startswith("animated texture +0lamp"))
    assert "+1lamp" in line and "+0lamp," not in line and "+2lamp" not in line


def test_a_plus_name_without_a_frame_letter_is_renamed(tmp_path):
    textures, warnings = _compile(tmp_path, ["+xyz"])
    assert "+xyz" not in textures and "_xyz" in textures
    assert any("'+xyz'" in w for w in warnings)


def test_a_sky_stand_in_has_both_halves():
    from brushwork.formats.miptex import stand_in

    sky = stand_in("sky4")
    assert (sky.width, sky.height) == (256, 128)
    rows = [sky.mips[0][y * 256:(y + 1) * 256] for y in range(128)]
    near = b"".join(r[:128] for r in rows)
    far = b"".join(r[128:] for r in rows)
    assert 0 not in far                       # the far layer is opaque
    assert near.count(0) > len(near) // 2     # the near one mostly shows it through


def test_bsp29_takes_no_more_leaves_than_engines_load():
    import numpy as np

    from brushwork.formats import bspfile

    bsp = bspfile.Bsp(version=bspfile.BSP29)
    bsp.leaves = np.zeros(32767, bsp.leaves.dtype)
    assert bspfile.bsp29_overflow(bsp) is None
    bsp.leaves = np.zeros(32768, bsp.leaves.dtype)
    assert "leaves" in bspfile.bsp29_overflow(bsp)
    assert bspfile.choose_version(bsp)[0] == bspfile.BSP2


def test_a_wad_texture_not_a_multiple_of_16_is_named(tmp_path):
    pixels = bytes(24 * 40)
    wad = [MipTexture("odd", 24, 40, make_mips(24, 40, pixels))]
    textures, warnings = _compile(tmp_path, ["odd"], wad)
    assert (textures["odd"].width, textures["odd"].height) == (24, 40)
    assert sum("'odd' is 24 x 40" in w for w in warnings) == 1
