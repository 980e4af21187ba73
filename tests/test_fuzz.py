"""Seeded fuzzing of every stage: mutated .map files for bsp; corrupted .bsp, .prt and lights
files for vis, light and view. Every case must end with exit 0 and an output `brushwork check`
passes, or exit 2 and one line `FILE[:LINE:COL]: error: ...`; never a traceback, a crash or a
hang; the input files byte-identical (a stage's own outputs aside); no process left behind.

The cases run in a child process (tests/fuzz_driver.py), one after another, so a crash in a
kernel is caught, named and the rest still run. `-m slow` runs the large version.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from brushwork.cli import main as cli_main
from brushwork.formats.mapbuild import box, entity, hollow, level

HERE = Path(__file__).resolve().parent
DRIVER = HERE / "fuzz_driver.py"
ERROR_LINE = re.compile(r"^(?P<file>.+?)(?::(?P<line>\d+)(?::(?P<col>\d+))?)?: error: \S")

WEIRD = ["nan", "inf", "-inf", "1e400", "-1e300", "1e30", "x", "", "0x1f", "1_0", "9" * 400,
         "-0", "1e-300", "65536", "2000000", "3.", ".5e", "+-1", "1e", '"', "(", ")", "{", "}",
         "//", "\t", "0 0", "1 2 3 4", "-1", "255 255 255", "100000000", "1e9 0 0"]
KEYS = ["origin", "angle", "angles", "mangle", "light", "_color", "wait", "delay", "style",
        "_bounce", "_sunlight", "_sunlight_mangle", "_dirt", "_minlight", "_range",
        "_external_map", "_external_map_scale", "_anglescale", "_softangle", "target",
        "_nofill", "classname", "model"]
CHARS = '{}()[]"/\\\r\n\t\0 0123456789.-+eE\x7f\xff'
NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e-?\d+)?")


def base_level(folder: Path) -> dict[str, Path]:
    """A small lit level with a door, a pillar and water: .map, .bsp, .prt, .lit, lights."""
    world = hollow(-256, -256, 0, 256, 256, 192, "wall")
    world.append(box(-32, -32, 0, 32, 32, 128, "rock"))
    world.append(box(64, 64, 0, 192, 192, 24, "*water"))
    text = level(world, [{"classname": "info_player_start", "origin": "-128 -128 32",
                          "angle": "45"},
                         {"classname": "light", "origin": "0 0 160", "light": "300",
                          "_color": "255 200 160"},
                         {"classname": "light", "origin": "-160 160 96", "light": "200",
                          "wait": "2", "delay": "1"}],
                 worldspawn={"_sunlight": "0"})
    text += entity({"classname": "func_door", "angle": "-1", "origin": "0 0 0"},
                   [box(-200, 100, 0, -136, 116, 96, "door")])
    path = folder / "base.map"
    path.write_text(text)
    assert cli_main(["bsp", str(path)]) == 0
    assert cli_main(["vis", str(folder / "base.bsp")]) == 0
    rad = folder / "base.rad"
    rad.write_text("// glowing textures\nrock 255 128 0 200\nwall 0.5 0.5 1 50\n")
    assert cli_main(["light", str(folder / "base.bsp")]) == 0
    return {"map": path, "bsp": folder / "base.bsp", "prt": folder / "base.prt",
            "lit": folder / "base.lit", "rad": rad}


# mutations -------------------------------------------------------------------------------
def mutate_text(text: str, rng: np.random.Generator) -> str:
    for _ in range(int(rng.integers(1, 4))):
        op = int(rng.integers(0, 9))
        n = len(text)
        if op <= 1:  # a number replaced by something odd (the most telling mutation)
            nums = list(NUMBER.finditer(text))
            if nums:
                m = nums[int(rng.integers(len(nums)))]
                text = text[:m.start()] + str(rng.choice(WEIRD)) + text[m.end():]
        elif op == 2 and n:
            i = int(rng.integers(n))
            text = text[:i] + CHARS[int(rng.integers(len(CHARS)))] + text[i + 1:]
        elif op == 3 and n:
            i = int(rng.integers(n))
            text = text[:i] + text[i + int(rng.integers(1, 24)):]
        elif op == 4:
            lines = text.split("\n")
            i = int(rng.integers(len(lines)))
            lines.insert(i, lines[i])
            text = "\n".join(lines)
        elif op == 5 and n:
            text = text[:int(rng.integers(n))]
        elif op == 6:
            text = text.replace("\n", str(rng.choice(["\r", "\r\n", "\n\n", " \n"])))
        elif op == 7:
            starts = [m.end() for m in re.finditer(r"^\{\n", text, re.M)]
            if starts:
                i = starts[int(rng.integers(len(starts)))]
                key, value = rng.choice(KEYS), rng.choice(WEIRD)
                text = text[:i] + f'"{key}" "{value}"\n' + text[i:]
        else:
            lines = text.split("\n")
            i, j = (int(v) for v in rng.integers(len(lines), size=2))
            lines[i], lines[j] = lines[j], lines[i]
            text = "\n".join(lines)
    return text


def corrupt_bsp(data: bytes, rng: np.random.Generator, lumps=None) -> bytes:
    """The file with one to three corruptions; `lumps`: only inside those lumps."""
    buf = bytearray(data)
    header = np.frombuffer(bytes(buf[4:124]), "<i4").reshape(15, 2)
    for _ in range(int(rng.integers(1, 4))):
        op = int(rng.integers(0, 6)) if lumps is None else int(rng.integers(0, 2))
        lump = int(rng.integers(15)) if lumps is None else int(rng.choice(lumps))
        ofs, length = (int(v) for v in header[lump])
        length = max(0, min(length, len(buf) - ofs))  # a truncated file ends sooner
        if op == 0 and length >= 4:  # random bytes inside one lump
            for _ in range(int(rng.integers(1, 9))):
                i = ofs + int(rng.integers(length))
                buf[i] = int(rng.integers(256))
        elif op == 1 and length >= 4:  # a 4-byte field set to something hostile
            i = ofs + 4 * int(rng.integers(length // 4))
            value = rng.choice([np.float32("nan"), np.float32("inf"), np.float32(3e38),
                                np.int32(-1), np.int32(2 ** 31 - 1), np.int32(65535),
                                np.int32(-32768), np.float32(0.0)])
            buf[i:i + 4] = np.array([value]).tobytes()[:4]
        elif op == 2:  # the directory itself
            i = 4 + 4 * int(rng.integers(30))
            buf[i:i + 4] = np.int32(rng.integers(-10, len(buf) + 10)).tobytes()
        elif op == 3:
            buf = buf[:int(rng.integers(len(buf)))]
            if len(buf) < 124:
                break
        elif op == 4 and length >= 2:  # 16-bit fields (BSP29 edges, faces, leaves)
            i = ofs + 2 * int(rng.integers(length // 2))
            buf[i:i + 2] = np.int16(rng.choice([-1, 32767, -32768, 0, 1000])).tobytes()
        else:
            i = int(rng.integers(len(buf)))
            buf[i] ^= 1 << int(rng.integers(8))
    return bytes(buf)


# cases -----------------------------------------------------------------------------------
def make_cases(base: dict[str, Path], root: Path, seed: int, count: int,
               view: bool) -> list[dict]:
    rng = np.random.default_rng(seed)
    map_text = base["map"].read_text()
    kinds = ["bsp"] * 4 + ["vis"] * 2 + ["light"] * 3 + (["view"] if view else [])
    cases = []
    for i in range(count):
        kind = kinds[int(rng.integers(len(kinds)))]
        d = root / f"c{i:05d}"
        d.mkdir()
        case: dict = {"kind": kind, "dir": str(d)}
        if kind == "bsp":
            (d / "level.map").write_bytes(mutate_text(map_text, rng).encode("latin-1",
                                                                            "replace"))
            case["argv"] = ["bsp", str(d / "level.map")]
            case["check"] = str(d / "level.bsp")
            case["inputs"] = ["level.map"]
            case["outputs"] = ["level.bsp", "level.prt", "level.pts"]
        else:
            bsp, prt, rad = d / "level.bsp", d / "level.prt", d / "level.rad"
            # what the stage reads: vis the .bsp and .prt, light the .bsp and lights file
            what = rng.choice({"vis": ["bsp", "prt"], "light": ["bsp", "rad"]}.get(kind, ["bsp"]))
            data = base["bsp"].read_bytes()
            if what == "bsp":
                # a third of them only in the lumps of data (entities, PVS, lighting), which
                # a stage may well accept
                data = corrupt_bsp(data, rng, lumps=(0, 4, 8) if rng.random() < 0.33 else None)
            bsp.write_bytes(data)
            prt_text = base["prt"].read_text()
            prt.write_text(mutate_text(prt_text, rng) if what == "prt" else prt_text)
            rad_text = base["rad"].read_text()
            rad.write_text(mutate_text(rad_text, rng) if what == "rad" else rad_text)
            shutil.copy(base["lit"], d / "level.lit")
            case["inputs"] = ["level.bsp", "level.prt", "level.rad", "level.lit"]
            case["check"] = str(bsp)
            if kind == "vis":
                case["argv"] = ["vis", str(bsp)]
                case["outputs"] = ["level.bsp"]
            elif kind == "light":
                case["argv"] = ["light", str(bsp), "--lights", str(rad)]
                case["outputs"] = ["level.bsp", "level.lit"]
            else:
                case["argv"] = ["view", str(bsp), "--screenshot", str(d / "shot.png"),
                                "--size", "64x48"]
                case["outputs"] = ["shot.png"]
                case["check"] = None
        case["digests"] = {name: _digest(d / name) for name in case["inputs"]}
        cases.append(case)
    return cases


def _digest(path: Path) -> str:
    return hashlib.sha1(path.read_bytes()).hexdigest()


def run_driver(cases: list[dict], folder: Path) -> dict[int, dict]:
    """Every case's result; a case the driver died in gets {"code": "crash", ...}."""
    spec = folder / "cases.json"
    spec.write_text(json.dumps([{"argv": c["argv"], "check": c["check"]} for c in cases]))
    results: dict[int, dict] = {}
    first = 0
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(HERE.parent / "src"), os.environ.get("PYTHONPATH", "")]))
    while first < len(cases):
        proc = subprocess.run([sys.executable, str(DRIVER), str(spec), str(first)],
                              capture_output=True, text=True, env=env, cwd=folder)
        started = None
        for row in proc.stdout.splitlines():
            msg = json.loads(row)
            if "start" in msg:
                started = msg["start"]
            else:
                results[msg["done"]] = msg
                started = None
        if started is None:
            break
        results[started] = {"code": "crash", "signal": -proc.returncode,
                            "stderr": proc.stderr[-2000:]}
        first = started + 1
    return results


def verify(case: dict, result: dict) -> str | None:
    """What is wrong with one case's outcome, or None."""
    d = Path(case["dir"])
    code = result.get("code")
    if result.get("traceback") or result.get("traceback_in_stderr"):
        return f"traceback: {result.get('traceback', '')[-800:]}"
    if code not in (0, 2):
        return f"exit {code}: {result.get('stderr', '')[-800:]} {result.get('errors')}"
    if result.get("children"):
        return f"processes left behind: {result['children']}"
    changed = [n for n, h in case["digests"].items()
               if not (d / n).exists() or _digest(d / n) != h]
    if code == 2:
        if len(result["errors"]) != 1:
            return f"exit 2 with {len(result['errors'])} error lines: {result['errors']}"
        m = ERROR_LINE.match(result["errors"][0])
        if m is None or not m.group("file").startswith(str(d)):
            return f"error line does not name the file: {result['errors'][0]!r}"
        if changed:
            return f"exit 2 but inputs changed: {changed}"
        made = {p.name for p in d.iterdir()} - set(case["digests"]) - {"cases.json"}
        made = {n for n in made if not n.endswith(".log")}
        if made:
            return f"exit 2 but files written: {sorted(made)}"
        return None
    if [n for n in changed if n not in case["outputs"]]:
        return f"inputs changed: {changed}"
    if case["check"] and result.get("check") != 0:
        return f"exit 0 but check says {result.get('check')}: {result.get('check_errors')}"
    return None


def fuzz(tmp_path: Path, seed: int, count: int) -> Counter:
    base = base_level(_mkdir(tmp_path / "base"))
    try:
        from brushwork.viewer.headless import NoGLContext, create_context

        create_context().release()
        view = True
    except (ImportError, NoGLContext, Exception):  # noqa: BLE001 - any reason GL is absent
        view = False
    cases = make_cases(base, _mkdir(tmp_path / "cases"), seed, count, view)
    results = run_driver(cases, tmp_path)
    problems = []
    tally: Counter = Counter()
    for i, case in enumerate(cases):
        result = results.get(i, {"code": "missing"})
        tally[f"{case['kind']} exit {result.get('code')}"] += 1
        problem = verify(case, result)
        if problem:
            problems.append(f"case {i} ({case['kind']}, {case['dir']}): {problem}")
    print("fuzz", seed, count, dict(sorted(tally.items())))
    assert not problems, "\n".join(problems[:20])
    return tally


def _mkdir(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    return path


pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(),
                                reason="the driver lists child processes through /proc")


def test_fuzz_every_stage(tmp_path):
    tally = fuzz(tmp_path, seed=11, count=240)
    assert sum(tally.values()) == 240
    # the mix must reach both outcomes for each stage, or it tests nothing
    for kind in ("bsp", "vis", "light"):
        assert tally[f"{kind} exit 0"] and tally[f"{kind} exit 2"], tally


@pytest.mark.slow
def test_fuzz_large(tmp_path):
    fuzz(tmp_path, seed=int(os.environ.get("BRUSHWORK_FUZZ_SEED", "1111")),
         count=int(os.environ.get("BRUSHWORK_FUZZ_CASES", "3000")))
