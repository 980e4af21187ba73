"""The same input gives the same bytes: bsp, vis and light, run twice and at 1 and 2 threads."""

from __future__ import annotations

import hashlib
import shutil

from brushwork.cli import main as cli_main
from brushwork.formats.mapbuild import box, hollow, level
from brushwork.vis import compile as vis_compile


def pillars() -> str:
    """Rooms of pillars: hundreds of portals, lights that reach round corners."""
    world = hollow(-512, -512, 0, 512, 512, 256, "wall")
    for i in range(6):
        for j in range(6):
            x, y = -448 + i * 160, -448 + j * 160
            world.append(box(x, y, 0, x + 32 + 8 * (i % 3), y + 32 + 8 * (j % 2),
                             64 + 24 * ((i + j) % 6), "rock"))
    lights = [{"classname": "light", "origin": f"{x} {y} 200", "light": "250"}
              for x in (-300, 0, 300) for y in (-300, 300)]
    return level(world, [{"classname": "info_player_start", "origin": "-480 -480 32"},
                         *lights], worldspawn={"_bounce": "1"})


def digests(folder, name="level") -> dict[str, str]:
    return {p.name: hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.iterdir()) if p.name.startswith(name)
            and p.suffix in (".bsp", ".prt", ".lit", ".pts")}


def test_same_bytes_twice_and_at_any_thread_count(tmp_path, monkeypatch):
    # the pool even for this level's few hundred portals, so two threads really are two
    monkeypatch.setattr(vis_compile, "POOL_MIN_PORTALS", 0)
    text = pillars()
    runs = []
    for run, threads in enumerate((1, 2, 2, 1)):
        d = tmp_path / f"run{run}"
        d.mkdir()
        (d / "level.map").write_text(text)
        stages = {}
        assert cli_main(["bsp", str(d / "level.map")]) == 0
        stages["bsp"] = digests(d)
        assert cli_main(["vis", str(d / "level.bsp"), "--threads", str(threads)]) == 0
        stages["vis"] = digests(d)
        assert cli_main(["light", str(d / "level.bsp"), "--threads", str(threads)]) == 0
        stages["light"] = digests(d)
        runs.append(stages)
        if run:
            shutil.rmtree(d)
    for stage in ("bsp", "vis", "light"):
        assert all(r[stage] == runs[0][stage] for r in runs), stage
    assert set(runs[0]["light"]) == {"level.bsp", "level.prt", "level.lit"}
