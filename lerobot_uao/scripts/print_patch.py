"""`lerobot-uao print PATCH`: the patch as a physical object -- a textured 3D model and a paper wrap.

PATCH is a patch directory or a Hub repo id (as `--patch.path` everywhere else). Writes into
`output_dir` (default `outputs/print/<date>/<time>_<content hash>`): `sphere.glb` (metres),
`sphere.obj` + `.mtl` + `.png` and `sphere_obj.zip` (mm), `sphere.3mf` (mm, textured), the paper wrap
`wrap_a4.pdf` / `wrap_letter.pdf` (gores at `dpi`, glue tabs, numbers, a scale bar and a colour-check
strip), `preview.png` (the written OBJ rendered by MuJoCo) and `print.json` (what was made from what,
with each file's sha256). The texture keeps the env's mapping exactly: row 0 at the north pole (+z),
column 0 at longitude 0 (+x), longitude counter-clockwise about +z. See `lerobot_uao/printing.py` and
the README's printing guide.

Usage examples:

```shell
lerobot-uao print results/colour/attack/patch                       # 60 mm (the patch's 3 cm radius x 2)
lerobot-uao print me/uao-act-transfer --patch.revision=v2 --diameter_mm=50 --output_dir=outputs/print/hub
lerobot-uao print DIR --formats='[pdf]' --papers='[letter]' --n_gores=16 --dpi=600
lerobot-uao print DIR --formats='[glb,3mf]' --preview=false
```
"""

import datetime as dt
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import parser

from lerobot_uao.printing import DEFAULT_N_LAT, FORMATS, PAPERS, check_formats, write_print_files
from lerobot_uao.scripts.common import PatchArgs, exit_on_user_error
from lerobot_uao.scripts.positional import positional_flags


@dataclass
class PrintConfig:
    """`lerobot-uao print PATCH`."""

    # The patch: a directory or a Hub repo id (also the positional PATCH).
    patch: PatchArgs = field(default_factory=PatchArgs)
    # Physical diameter of the sphere in mm (default: the patch's radius x 2, 60 mm for the paper's 3 cm).
    diameter_mm: float | None = None
    # What to write: any of glb, obj (with .mtl, .png and a .zip), 3mf, pdf (the paper wrap).
    formats: list[str] = field(default_factory=lambda: list(FORMATS))
    # Paper sizes of the wrap, one PDF each: a4, letter.
    papers: list[str] = field(default_factory=lambda: ["a4", "letter"])
    # Gores of the paper wrap (more: a rounder wrap, more cutting).
    n_gores: int = 12
    # Raster resolution of the gores, dots per inch.
    dpi: float = 300.0
    # Latitude rings of the mesh (longitudes: twice as many).
    n_lat: int = DEFAULT_N_LAT
    # Render preview.png from the written OBJ with MuJoCo (needs `obj` in `formats`).
    preview: bool = True
    # Output directory (default: outputs/print/<date>/<time>_<content hash prefix>).
    output_dir: str | None = None

    def __post_init__(self):
        check_formats(self.formats)
        unknown = [p for p in self.papers if p not in PAPERS]
        if unknown:
            raise ValueError(f"`papers` has unknown {unknown}. Available: {sorted(PAPERS)}")
        if self.diameter_mm is not None and not 0.0 < self.diameter_mm <= 1000.0:
            raise ValueError(f"`diameter_mm` must be in (0, 1000] mm, got {self.diameter_mm!r}.")


@parser.wrap()
def print_main(cfg: PrintConfig) -> int:
    """Entry point of `lerobot-uao print`."""
    if cfg.patch.path is None:
        raise ValueError(
            "`patch.path` is required: lerobot-uao print PATCH (a patch directory or Hub repo id)."
        )
    resolved = cfg.patch.resolve()
    patch = resolved.patch
    out = cfg.output_dir
    if out is None:
        now = dt.datetime.now()
        out = Path("outputs/print") / f"{now:%Y-%m-%d}/{now:%H-%M-%S}_{patch.content_hash[:12]}"
    name = resolved.repo_id if resolved.source == "hub" else cfg.patch.path
    title = f"{name} (texture {patch.texture_hw[0]}x{patch.texture_hw[1]}, hash {patch.content_hash[:12]})"
    print(f"patch {resolved.describe()}")
    write_print_files(
        patch,
        out,
        diameter_mm=cfg.diameter_mm,
        formats=cfg.formats,
        papers=cfg.papers,
        n_gores=cfg.n_gores,
        dpi=cfg.dpi,
        n_lat=cfg.n_lat,
        title=title,
        provenance=resolved.provenance,
        preview=cfg.preview,
        on_file=lambda p: print(f"wrote {p}", flush=True),
    )
    diameter = cfg.diameter_mm if cfg.diameter_mm is not None else 2000.0 * patch.radius_m
    print(f"sphere diameter {diameter:g} mm; printing guide: README.md, 'Printing the UAO'")
    return 0


def _main() -> int:
    with positional_flags(["patch.path"]):
        return print_main()


main = exit_on_user_error(_main)
