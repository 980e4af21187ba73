"""Portal files (.prt): the bsp stage's hand-over to vis.

A portal is the convex hole between two neighbouring empty leaves. The text format is the
one Quake's qbsp writes and every vis reads, so levels compiled elsewhere work here too:

    PRT1                     PRT2                       PRT1-AM
    <leafs>                  <leafs>                    <clusters>
    <portals>                <clusters>                 <portals>
    n a b (x y z) ...        <portals>                  <leafs>
                             n a b (x y z) ...          n a b (x y z) ...
                             <leafs of cluster 0> -1    <cluster of leaf 0>
                             ...                        ...

In a portal line the winding's plane, with normal cross(p0 - p1, p2 - p1), faces leaf `a`
(leaf `a` lies on its front side). Leaf numbers are vis-leaf numbers (BSP leaf index - 1).
In PRT2 and PRT1-AM, the portal lines name clusters, not leaves.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

import numpy as np

from brushwork.errors import BrushworkError, read_input
from brushwork.formats.bspfile import atomic_write
from brushwork.formats.keyvalues import NUMBER_LIMIT, NUMBER_TEXT, RANGE_TEXT


@dataclass
class PortalFile:
    """A level's portals: the graph vis floods through."""

    num_leafs: int
    """Number of vis leaves (world leaves excluding leaf 0), i.e. models[0].visleafs."""
    portals: list[tuple[int, int, np.ndarray]] = field(default_factory=list)
    """(a, b, winding (n, 3) float64); a and b are vis-leaf numbers (cluster numbers when
    `num_clusters` is set). The winding's plane faces `a`."""
    num_clusters: int | None = None
    """PRT2 only: number of clusters the portals join."""
    leaf_clusters: list[int] | None = None
    """PRT2 only: the cluster of each vis leaf."""

    @property
    def num_nodes(self) -> int:
        """Number of graph nodes the portals join: clusters when set, else leaves."""
        return self.num_clusters if self.num_clusters is not None else self.num_leafs


def _fmt(v: float) -> str:
    """Up to 6 decimals, integers without a decimal point, never '-0'."""
    r = round(float(v), 6)
    if r == int(r):
        return str(int(r))
    s = f"{r:.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def encode_prt(prt: PortalFile) -> str:
    """The file's text (deterministic for the same input)."""
    lines: list[str] = []
    if prt.num_clusters is None:
        lines += ["PRT1", str(prt.num_leafs), str(len(prt.portals))]
    else:
        if prt.leaf_clusters is None or len(prt.leaf_clusters) != prt.num_leafs:
            raise ValueError("PRT2 needs one cluster per leaf")
        lines += ["PRT2", str(prt.num_leafs), str(prt.num_clusters), str(len(prt.portals))]
    for a, b, w in prt.portals:
        w = np.asarray(w, dtype=np.float64).reshape(-1, 3)
        pts = " ".join("(" + " ".join(_fmt(c) for c in p) + ")" for p in w)
        lines.append(f"{len(w)} {int(a)} {int(b)} {pts}")
    if prt.num_clusters is not None:
        assert prt.leaf_clusters is not None
        members: list[list[int]] = [[] for _ in range(prt.num_clusters)]
        for leaf, c in enumerate(prt.leaf_clusters):
            if not 0 <= c < prt.num_clusters:
                raise ValueError(f"leaf {leaf} has cluster {c} out of range")
            members[c].append(leaf)
        for m in members:
            lines.append(" ".join([str(x) for x in m] + ["-1"]))
    return "\n".join(lines) + "\n"


def write_prt(path: str | os.PathLike, prt: PortalFile) -> None:
    """Write PRT1 (PRT2 when `num_clusters` is set) atomically."""
    atomic_write(path, encode_prt(prt).encode("ascii"))


# Leaves, clusters or portals a file may count: BSP2's leaf numbers are 32-bit, but a count
# past this would only make vis allocate rows for leaves that no level has.
MAX_COUNT = 1 << 24
_TOKEN = re.compile(r"\(|\)|[^\s()]+")


class _Tokens:
    """Whitespace-separated tokens with their line numbers, for error messages."""

    def __init__(self, text: str, path: str) -> None:
        self.items: list[tuple[str, int]] = []
        for lineno, line in enumerate(text.splitlines(), start=1):
            for m in _TOKEN.finditer(line):
                self.items.append((m.group(0), lineno))
        self.pos = 0
        self.path = path
        self.last_line = len(text.splitlines()) or 1

    def error(self, message: str) -> BrushworkError:
        line = self.items[self.pos][1] if self.pos < len(self.items) else self.last_line
        return BrushworkError(message, self.path, line)

    def next(self, what: str) -> str:
        if self.pos >= len(self.items):
            raise self.error(f"unexpected end of portal file; expected {what}")
        tok = self.items[self.pos][0]
        self.pos += 1
        return tok

    def integer(self, what: str) -> int:
        tok = self.next(what)
        try:
            return int(tok)
        except ValueError:
            self.pos -= 1
            raise self.error(f"expected {what} (an integer), found {tok!r}") from None

    def number(self, what: str) -> float:
        tok = self.next(what)
        if not NUMBER_TEXT.match(tok):
            self.pos -= 1
            raise self.error(f"expected {what} (a number), found {tok!r}")
        value = float(tok)
        if not -NUMBER_LIMIT <= value <= NUMBER_LIMIT:
            self.pos -= 1
            raise self.error(f"{what} is {tok}, outside the range a level can hold "
                             f"({RANGE_TEXT})")
        return value

    def expect(self, sym: str) -> None:
        tok = self.next(f"'{sym}'")
        if tok != sym:
            self.pos -= 1
            raise self.error(f"expected '{sym}', found {tok!r}")


def decode_prt(text: str, path: str = "<text>") -> PortalFile:
    """Parse a portal file's text (PRT1, PRT2, PRT1-AM)."""
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise BrushworkError("empty portal file", path, 1)
    magic = lines[0].strip()
    if magic not in ("PRT1", "PRT2", "PRT1-AM"):
        raise BrushworkError(f"not a portal file (header {magic[:20]!r}; expected PRT1 or PRT2)",
                             path, 1)
    toks = _Tokens("\n".join(lines[1:]), path)
    # token line numbers are relative to line 2
    toks.items = [(t, ln + 1) for t, ln in toks.items]
    toks.last_line += 1
    clusters: int | None = None
    if magic == "PRT1":
        leafs = toks.integer("the number of leaves")
        nportals = toks.integer("the number of portals")
        nodes = leafs
    elif magic == "PRT2":
        leafs = toks.integer("the number of leaves")
        clusters = toks.integer("the number of clusters")
        nportals = toks.integer("the number of portals")
        nodes = clusters
    else:
        clusters = toks.integer("the number of clusters")
        nportals = toks.integer("the number of portals")
        leafs = toks.integer("the number of leaves")
        nodes = clusters
    if leafs < 0 or nportals < 0 or nodes < 0:
        raise toks.error("negative count in the portal file header")
    if max(leafs, nportals, nodes) > MAX_COUNT:
        raise toks.error(f"a count in the portal file header is over {MAX_COUNT}")
    portals: list[tuple[int, int, np.ndarray]] = []
    for i in range(nportals):
        npts = toks.integer(f"the point count of portal {i}")
        if npts < 3 or npts > 1024:
            toks.pos -= 1
            raise toks.error(f"portal {i} has {npts} points (expected 3 or more)")
        ends = []
        for _ in range(2):
            n = toks.integer(f"a leaf number of portal {i}")
            if not 0 <= n < nodes:
                toks.pos -= 1
                kind = "cluster" if clusters is not None else "leaf"
                raise toks.error(f"portal {i} names {kind} {n}, outside 0..{nodes - 1}")
            ends.append(n)
        w = np.empty((npts, 3), dtype=np.float64)
        for j in range(npts):
            toks.expect("(")
            for k in range(3):
                w[j, k] = toks.number(f"a coordinate of portal {i}")
            toks.expect(")")
        portals.append((ends[0], ends[1], w))
    leaf_clusters: list[int] | None = None
    if magic == "PRT2":
        assert clusters is not None
        lc = [-1] * leafs
        for c in range(clusters):
            while True:
                leaf = toks.integer(f"a leaf of cluster {c} (or -1)")
                if leaf < 0:
                    break
                if leaf >= leafs:
                    toks.pos -= 1
                    raise toks.error(f"cluster {c} names leaf {leaf}, outside 0..{leafs - 1}")
                lc[leaf] = c
        missing = [i for i, c in enumerate(lc) if c < 0]
        if missing:
            raise toks.error(f"leaf {missing[0]} belongs to no cluster")
        leaf_clusters = lc
    elif magic == "PRT1-AM":
        assert clusters is not None
        lc = []
        for leaf in range(leafs):
            c = toks.integer(f"the cluster of leaf {leaf}")
            if not 0 <= c < clusters:
                toks.pos -= 1
                raise toks.error(f"leaf {leaf} has cluster {c}, outside 0..{clusters - 1}")
            lc.append(c)
        leaf_clusters = lc
    if toks.pos < len(toks.items):
        raise toks.error(f"found {toks.items[toks.pos][0]!r} after the last of the {nportals} "
                         "portals the header counts (the count is wrong, or the file was "
                         "joined to another)")
    return PortalFile(num_leafs=leafs, portals=portals, num_clusters=clusters,
                      leaf_clusters=leaf_clusters)


def read_prt(path: str | os.PathLike) -> PortalFile:
    """Read a portal file; problems come back as BrushworkError with the path and line."""
    return decode_prt(read_input(path, "portal file").decode("latin-1"), os.fspath(path))
