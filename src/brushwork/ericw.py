"""Command lines written for ericw-tools (qbsp, vis, light), as TrenchBroom profiles run them.

brushwork's stages declare their own options in both spellings (`-fast` and `--fast`).
What this module adds is what argparse cannot say: the ericw options that brushwork does
not implement (named in a warning and skipped with their values, so the run goes on), and
options whose number may be left out (`light -bounce X.bsp` means one bounce).
"""

from __future__ import annotations

from collections.abc import Callable, Collection

# How many values an option takes: 0, 1, 3; "?" an optional number; "*" any numbers.
Arity = int | str

# Options every ericw tool has that brushwork does not implement.
_COMMON: dict[str, Arity] = {
    "-gamedir": 1, "-basedir": 1, "-filepriority": 1, "-path": 1, "-defaultpaths": 0,
    "-nodefaultpaths": 0, "-q2rtx": 0, "-lowpriority": "?",
}

# ericw options brushwork's stages do not implement, by stage, with the values each takes.
UNIMPLEMENTED: dict[str, dict[str, Arity]] = {
    "bsp": {
        **_COMMON,
        "-nofill": 0, "-filltype": 1, "-filldetail": "?", "-nomerge": 0, "-noedgereuse": 0,
        "-noskip": 0, "-nodetail": 0, "-onlyents": 0, "-loghulls": 0, "-logbmodels": 0,
        "-chop": 0, "-nochop": 0, "-chopfragment": 0, "-splitsky": 0, "-splitspecial": 0,
        "-litwater": 0, "-transwater": 0, "-notranswater": 0, "-oldaxis": 0, "-nooldaxis": 0,
        "-forcegoodtree": 0, "-q2bsp": 0, "-qbism": 0, "-hexen2": 0, "-2psb": 0,
        "-allowupgrade": 0, "-noallowupgrade": 0, "-hlbsp": 0, "-add": 1, "-leakdist": "?",
        "-subdivide": "?", "-nosubdivide": 0, "-lmscale": 1, "-software": 0,
        "-nosoftware": 0, "-xwadpath": 1, "-oldrottex": 0, "-midsplitsurffraction": 1,
        "-midsplitbrushfraction": 1, "-maxnodesize": "?", "-wrbrushes": 0,
        "-wrbrushesonly": 0, "-bmodelcontents": 0, "-notriggermodels": 0, "-notex": 0,
        "-missing_textures_as_zero_size": 0, "-notjunc": 0, "-tjunc": 1,
        "-noextendedsurfflags": 0, "-omitdetail": 0, "-omitdetailwall": 0,
        "-omitdetailillusionary": 0, "-omitdetailfence": 0, "-convert": 1,
        "-includeskip": 0, "-threads": 1, "-aliasdef": 1, "-texturedefs": 1, "-epsilon": 1,
        "-leaktest": 0,
        "-microvolume": 1, "-outsidedebug": 0, "-debugchop": 0, "-debugleak": 0,
        "-debugbspbrushes": 0, "-debugleafvolumes": 0, "-debugexpand": "*", "-keepprt": 0,
        "-maxedges": 1, "-worldextent": 1, "-forceprt1": 0, "-objexport": 0,
    },
    "vis": {
        **_COMMON,
        "-noautoclean": 0, "-visdist": 1,
        "-phsonly": 0,
    },
    "light": {
        **_COMMON,
        "-gate": 1, "-sunsamples": "?", "-surflight_subdivide": "?", "-emissivequality": 1,
        "-world_units_per_luxel": 1, "-onlyents": 0, "-litonly": 0, "-nolighting": 0,
        "-nolights": 0, "-facestyles": 1, "-exportobj": 0, "-lmshift": 1,
        "-dirtdebug": 0, "-phongdebug": 0, "-bouncedebug": 0, "-bouncelightsdebug": 0,
        "-surflight_dump": 0, "-visapprox": 1, "-novisapprox": 0, "-phongdebug_obj": 0,
        "-debugoccluded": 0, "-debugneighbours": 0, "-debugmottle": 0, "-debugface": 3,
        "-debugvert": 3, "-highlightseams": 0, "-addmin": 0, "-lit2": 0, "-lux": 0,
        "-bspxlux": 0, "-lmscale": 1, "-bspxlit": 0, "-bspx": 0, "-bspxonly": 0, "-hdr": 0,
        "-bspxhdr": 0, "-novanilla": 0, "-wrnormals": 0, "-arghradcompat": 0,
        "-lightgrid": 0, "-lightgrid_dist": 3, "-lightgrid_format": 1,
        # worldspawn keys given as options, which brushwork's light does not read
        "-maxlight": 1, "-sun2": 1, "-sun2_color": 3, "-sun2_mangle": 3,
        "-lightmap_scale": 1, "-bouncecolorscale": 1, "-bouncelightsubdivision": 1,
        "-surflightscale": 1, "-surflight_atten": 1, "-surflightskyscale": 1,
        "-surflightsubdivision": 1, "-bouncestyled": 1, "-spotlightautofalloff": 1,
        "-surflight_radiosity": 1, "-sky_surface": 3, "-compilerstyle_start": 1,
        "-compilerstyle_max": 1, "-surflight_minlight_scale": 1,
    },
}
UNIMPLEMENTED["compile"] = {**UNIMPLEMENTED["bsp"], **UNIMPLEMENTED["vis"],
                            **UNIMPLEMENTED["light"]}

# Implemented options whose number may be left out, and the number that stands for it.
OPTIONAL_NUMBER: dict[str, dict[str, str]] = {
    "light": {"-bounce": "1", "-dirt": "1", "-soft": "-1"},
    "compile": {"-bounce": "1", "-dirt": "1", "-soft": "-1"},
}

# Worldspawn keys that light reads and that ericw's light takes as options (`-dist 2`),
# with how many numbers each takes. The option overrides the level's key for this run.
LIGHT_WORLDSPAWN: dict[str, tuple[str, int]] = {
    "light": ("light", 1), "minlight": ("_minlight", 1), "minlight_color": ("_minlight_color", 3),
    "dist": ("_dist", 1), "range": ("_range", 1), "anglescale": ("_anglescale", 1),
    "anglesense": ("_anglesense", 1), "sunlight": ("_sunlight", 1),
    "sunlight_mangle": ("_sunlight_mangle", 3), "sun_mangle": ("_sun_mangle", 3),
    "sunlight_color": ("_sunlight_color", 3), "sunlight2": ("_sunlight2", 1),
    "sunlight_color2": ("_sunlight_color2", 3), "sunlight2_color": ("_sunlight2_color", 3),
    "bouncescale": ("_bouncescale", 1), "gamma": ("_gamma", 1),
    "dirt": ("_dirt", 1), "sunlight_penumbra": ("_sunlight_penumbra", 1),
    "sunlight3": ("_sunlight3", 1), "sunlight_color3": ("_sunlight_color3", 3),
    "sunlight_dirt": ("_sunlight_dirt", 1), "sunlight2_dirt": ("_sunlight2_dirt", 1),
    "minlight_dirt": ("_minlight_dirt", 1), "dirtmode": ("_dirtmode", 1),
    "dirtdepth": ("_dirtdepth", 1), "dirtscale": ("_dirtscale", 1),
    "dirtgain": ("_dirtgain", 1), "dirtangle": ("_dirtangle", 1),
}


def is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def translate(stage: str, argv: list[str], warn: Callable[[str], None],
              known: Collection[str] = ()) -> list[str]:
    """The stage's arguments with unimplemented ericw options taken out (each named through
    `warn`) and left-out optional numbers filled in, ready for argparse. An option in
    `known` (the stage parser's own) is never taken out, even when listed above."""
    skip = {k: v for k, v in UNIMPLEMENTED.get(stage, {}).items() if k not in known}
    optional = OPTIONAL_NUMBER.get(stage, {})
    out: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        i += 1
        if arg == "--":
            out.extend(argv[i - 1:])
            break
        if arg in skip:
            arity = skip[arg]
            taken: list[str] = []
            if arity == "?" and i < len(argv) and is_number(argv[i]):
                taken = [argv[i]]
            elif arity == "*":
                while i + len(taken) < len(argv) and is_number(argv[i + len(taken)]):
                    taken.append(argv[i + len(taken)])
            elif isinstance(arity, int):
                taken = argv[i:i + arity]
            i += len(taken)
            shown = " ".join([arg, *taken])
            warn(f"{shown}: an ericw-tools option that brushwork {stage} does not "
                 "implement; ignored")
            continue
        out.append(arg)
        if arg in optional and (i >= len(argv) or not is_number(argv[i])):
            out.append(optional[arg])
    return out
