"""The UAO as a physical object: a textured 3D model and a paper wrap of a patch (`lerobot-uao print`).

The texture is mapped exactly as the env maps it (`lerobot_uao.envs.scene.uv_sphere`, README "The UAO"):
texel row 0 is the north pole (+z of the sphere's frame), column 0 is longitude 0 (+x), and longitude
grows counter-clockwise about +z. The 8-bit texel values are the env's (`round(255 x)`, what
`AlohaUAOEnv.set_texture` uploads).

3D model. The mesh is the env's own UV sphere (`uv_sphere`), finer (64 rings by default), at the chosen
diameter. Every file keeps the sphere's frame (+z is the north pole) and states its units:

    sphere.glb                 glTF 2.0 binary (trimesh), metres as glTF prescribes; the mesh is stored in
                               the sphere's frame under a node that turns +z into glTF's +y "up"
    sphere.obj/.mtl/.png       Wavefront OBJ (trimesh), millimetres (what slicers and print services
                               assume for OBJ), +z up; `sphere_obj.zip` bundles the three for upload
    sphere.3mf                 3MF with the Materials extension's texture2d (lib3mf, the 3MF
                               Consortium's library), millimetres, +z up, nearest-texel filter;
                               unique vertices, so the mesh is watertight as it is

The texture image is the patch's texels, each repeated f x f times (nearest neighbour, f so that the
image is at least 1024 px on its long side): a viewer's or printer's bilinear filtering then keeps
texel edges sharp, and every UV still lands on the texel the env shows there. GLB and OBJ need one UV
per vertex, so their seam and pole vertices are duplicated (same position, another UV); merge
coincident vertices to get the watertight solid (`trimesh.Trimesh.merge_vertices`; slicers do).

Paper wrap. The sphere's surface as `n_gores` gores, strips of longitude 360°/n from pole to pole in
the sinusoidal projection: a point at latitude ψ and longitude λ of gore k (centre λ_k) lies at
x = R (λ − λ_k) cos ψ east of the gore's central meridian and y = R ψ north of the equator, so the
gore's length is the meridian's (π R) and its width at every latitude the parallel's share
(2π R cos ψ / n). Looked at printed side up, north is up and longitude grows to the right, as on the
sphere seen from outside. Each gore is rasterized at `dpi` (nearest texel, a 0.5 mm bleed past its
west edge) and placed at its exact physical size; its east edge carries a glue tab. Every page has a
50 mm scale bar and a colour-check strip: the patch's own colours (its distinct 8-bit colours, or a
median-cut palette of 8 when it has more) beside sRGB references (white, greys, black, primaries,
secondaries). The PDF declares sRGB as its output intent (an ICC profile made by LittleCMS).

Example:
    >>> patch = Patch.load("results/colour/attack/patch")  # doctest: +SKIP
    >>> files = write_print_files(patch, "outputs/print/red", diameter_mm=60.0)  # doctest: +SKIP
    >>> sorted(p.name for p in files)  # doctest: +SKIP
    ['sphere.3mf', 'sphere.glb', 'sphere.mtl', 'sphere.obj', 'sphere.png', 'sphere_obj.zip', ...]
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import locale
import math
import zipfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from lerobot_uao.envs.scene import equirect_texel, uv_sphere
from lerobot_uao.patch import Patch

__all__ = [
    "FORMATS",
    "PAPERS",
    "GoreLayout",
    "GorePlacement",
    "Gores",
    "SphereMesh",
    "colour_palette",
    "gore_raster",
    "layout_gores",
    "sphere_mesh",
    "texture_image",
    "texture_u8",
    "uv_texel",
    "write_3mf",
    "write_glb",
    "write_obj",
    "write_print_files",
    "write_wrap_pdf",
]

# Paper sizes (width, height) in mm, portrait.
PAPERS: dict[str, tuple[float, float]] = {"a4": (210.0, 297.0), "letter": (215.9, 279.4)}
MM_PER_INCH = 25.4
# Rings of the printable mesh (longitudes: twice as many): 2.8 degree facets, 0.01 mm from the true
# sphere at 60 mm.
DEFAULT_N_LAT = 64
# Texture images are the texels repeated to at least this many pixels on the long side.
MIN_TEXTURE_PX = 1024
STEM = "sphere"
# The glTF node turns the sphere's +z (north) into glTF's +y (up): a -90 degree rotation about x.
Z_UP_TO_Y_UP = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]])
_TEXTURE_REL = "http://schemas.microsoft.com/3dmanufacturing/2013/01/3dtexture"

# Page furniture, mm.
MARGIN_MM = 10.0
HEADER_MM = 15.0
FOOTER_MM = 34.0
GAP_MM = 2.5
LABEL_MM = 6.5
NORTH_MM = 3.0
BLEED_MM = 0.5
SCALE_BAR_MM = 50.0
SWATCH_MM = 9.0
# Glue tabs stop short of the poles, where the gores are too narrow to glue.
TAB_MAX_LAT_DEG = 78.0
# sRGB references of the colour-check strip: name, 8-bit RGB.
SRGB_REFERENCES: tuple[tuple[str, tuple[int, int, int]], ...] = (
    ("white", (255, 255, 255)),
    ("75% grey", (191, 191, 191)),
    ("50% grey", (128, 128, 128)),
    ("25% grey", (64, 64, 64)),
    ("black", (0, 0, 0)),
    ("red", (255, 0, 0)),
    ("green", (0, 255, 0)),
    ("blue", (0, 0, 255)),
    ("cyan", (0, 255, 255)),
    ("magenta", (255, 0, 255)),
    ("yellow", (255, 255, 0)),
)


# ------------------------------------------------------------------------------------------ texture


def texture_u8(patch: Patch) -> np.ndarray:
    """The patch's texels as the env uploads them: (H, W, 3) uint8, round(255 x)."""
    return np.round(patch.texture * 255.0).astype(np.uint8)


def texture_image(texels: np.ndarray, min_px: int = MIN_TEXTURE_PX) -> Image.Image:
    """The texture as an RGB image, each texel repeated f x f times (f = ceil(min_px / max(H, W)))."""
    h, w = texels.shape[:2]
    f = max(1, math.ceil(min_px / max(h, w)))
    return Image.fromarray(np.repeat(np.repeat(texels, f, axis=0), f, axis=1), mode="RGB")


def uv_texel(uv: np.ndarray, texture_hw: tuple[int, int]) -> np.ndarray:
    """The texel a texture coordinate in the env's convention samples (nearest): (..., 2) (row, column).

    `uv` is (..., 2): u = longitude / 2π, v = polar angle / π (v = 0 at the north pole, image row 0), as
    `uv_sphere` builds them. The image-space coordinate of glTF is the same; OBJ and 3MF store 1 − v.
    """
    uv = np.asarray(uv, dtype=np.float64)
    h, w = int(texture_hw[0]), int(texture_hw[1])
    row = np.clip(np.floor(uv[..., 1] * h + 1e-9), 0, h - 1).astype(np.int64)
    col = np.mod(np.floor(uv[..., 0] * w + 1e-9), w).astype(np.int64)
    return np.stack([row, col], axis=-1)


# ------------------------------------------------------------------------------------------ 3D model


@dataclass(frozen=True)
class SphereMesh:
    """The printable sphere: the env's UV sphere, scaled.

    Attributes:
        vertices_mm: (V, 3) unique positions in the sphere's frame (+z north), mm.
        faces: (F, 3) vertex indices, counter-clockwise seen from outside.
        corner_uv: (F, 3, 2) texture coordinate of each face corner, env convention (see `uv_texel`).
        radius_mm: The radius.
    """

    vertices_mm: np.ndarray
    faces: np.ndarray
    corner_uv: np.ndarray
    radius_mm: float

    def split(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One vertex per (position, UV) pair, as GLB and OBJ store them: (vertices_mm, faces, uv)."""
        k = self.faces.size
        # Corners with the same vertex and the same UV share one output vertex.
        keys = np.concatenate([self.faces.reshape(k, 1).astype(np.float64), self.corner_uv.reshape(k, 2)], 1)
        unique, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        vertices = self.vertices_mm[unique[:, 0].astype(np.int64)]
        uv = self.corner_uv.reshape(k, 2)[first]
        return vertices, inverse.reshape(-1, 3).astype(np.int64), uv


def sphere_mesh(diameter_mm: float, n_lat: int = DEFAULT_N_LAT) -> SphereMesh:
    """The env's UV sphere (`uv_sphere(n_lat, 2 n_lat)`) at `diameter_mm`."""
    if n_lat < 4:
        raise ValueError(f"`n_lat` must be >= 4, got {n_lat!r}.")
    verts, faces, texcoords, face_tex = uv_sphere(n_lat=n_lat, n_lon=2 * n_lat)
    radius = float(diameter_mm) / 2.0
    return SphereMesh(verts * radius, faces.astype(np.int64), texcoords[face_tex], radius)


def _trimesh(mesh: SphereMesh, image: Image.Image, scale: float, material: Any):
    import trimesh
    from trimesh.visual.texture import TextureVisuals

    vertices, faces, uv = mesh.split()
    uv_gl = np.stack([uv[:, 0], 1.0 - uv[:, 1]], axis=1)  # trimesh keeps OpenGL's origin (lower left)
    result = trimesh.Trimesh(
        vertices * scale,
        faces,
        vertex_normals=vertices / np.linalg.norm(vertices, axis=1, keepdims=True),  # the sphere's own
        visual=TextureVisuals(uv=uv_gl, material=material, image=image),
        process=False,
    )
    return result


def write_glb(path: str | Path, mesh: SphereMesh, image: Image.Image) -> Path:
    """The textured sphere as glTF 2.0 binary (metres; a node turns +z north into glTF's +y up)."""
    import trimesh
    from trimesh.visual.material import PBRMaterial

    # Matte, like the scene's material (specular 0.2, shininess 0.1) and a printed or paper sphere.
    material = PBRMaterial(
        name=STEM,
        baseColorTexture=image,
        baseColorFactor=[255, 255, 255, 255],
        metallicFactor=0.0,
        roughnessFactor=1.0,
    )
    scene = trimesh.Scene()
    scene.add_geometry(
        _trimesh(mesh, image, 1e-3, material), node_name="uao", geom_name="uao", transform=Z_UP_TO_Y_UP
    )
    path = Path(path)
    path.write_bytes(scene.export(file_type="glb"))
    return path


def write_obj(directory: str | Path, mesh: SphereMesh, image: Image.Image) -> list[Path]:
    """sphere.obj + sphere.mtl + sphere.png (mm, +z up) and `sphere_obj.zip` bundling them."""
    from trimesh.exchange.obj import export_obj
    from trimesh.visual.material import SimpleMaterial

    material = SimpleMaterial(
        name=STEM,
        image=image,
        diffuse=[255, 255, 255, 255],
        ambient=[255, 255, 255, 255],
        specular=[0, 0, 0, 255],
        glossiness=1.0,
    )
    text, files = export_obj(
        _trimesh(mesh, image, 1.0, material),
        include_normals=True,
        include_texture=True,
        return_texture=True,
        mtl_name=f"{STEM}.mtl",
    )
    directory = Path(directory)
    written = [directory / f"{STEM}.obj"]
    written[0].write_text(text)
    for name, data in sorted(files.items()):
        (directory / name).write_bytes(data)
        written.append(directory / name)
    bundle = directory / f"{STEM}_obj.zip"
    with zipfile.ZipFile(bundle, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for p in written:
            z.write(p, arcname=p.name)
    return [*written, bundle]


@contextlib.contextmanager
def preserved_locale() -> Iterator[None]:
    """Restore the C locale on exit: lib3mf sets it to "C" when it writes or reads and leaves it so.

    Left alone, that switches Python's default text encoding (`locale.getpreferredencoding`) to ASCII
    for the rest of the process, and every later `Path.read_text()` of a UTF-8 file fails.
    """
    saved = locale.setlocale(locale.LC_ALL)
    try:
        yield
    finally:
        locale.setlocale(locale.LC_ALL, saved)


def write_3mf(
    path: str | Path, mesh: SphereMesh, image: Image.Image, title: str = "lerobot-uao sphere"
) -> Path:
    """The textured sphere as 3MF (mm, +z up, Materials extension texture2d, nearest filter), by lib3mf."""
    with preserved_locale():
        return _write_3mf(Path(path), mesh, image, title)


def _write_3mf(path: Path, mesh: SphereMesh, image: Image.Image, title: str) -> Path:
    import ctypes

    import lib3mf
    from lib3mf import Lib3MF

    wrapper = lib3mf.get_wrapper()
    model = wrapper.CreateModel()
    model.SetUnit(Lib3MF.ModelUnit.MilliMeter)
    meta = model.GetMetaDataGroup()
    meta.AddMetaData("", "Title", title, "string", False)
    meta.AddMetaData("", "Application", "lerobot-uao print", "string", False)
    obj = model.AddMeshObject()
    obj.SetName("uao")
    vec3, tri3 = ctypes.c_float * 3, ctypes.c_uint32 * 3
    obj.SetGeometry(
        [Lib3MF.Position(vec3(*p)) for p in mesh.vertices_mm.tolist()],
        [Lib3MF.Triangle(tri3(*t)) for t in mesh.faces.tolist()],
    )
    png = io.BytesIO()
    image.save(png, format="PNG")
    attachment = model.AddAttachment(f"/3D/Textures/{STEM}.png", _TEXTURE_REL)
    attachment.ReadFromBuffer(list(png.getvalue()))
    texture = model.AddTexture2DFromAttachment(attachment)
    texture.SetContentType(Lib3MF.TextureType.PNG)
    texture.SetFilter(Lib3MF.TextureFilter.Nearest)
    group = model.AddTexture2DGroup(texture)
    # 3MF's v grows up from the image's lower left: the env's v (from the top) flipped.
    corner_uv = mesh.corner_uv.reshape(-1, 2)
    unique_uv, inverse = np.unique(corner_uv, axis=0, return_inverse=True)
    ids = [group.AddTex2Coord(Lib3MF.Tex2Coord(float(u), float(1.0 - v))) for u, v in unique_uv.tolist()]
    corner_ids = np.asarray(ids, dtype=np.int64)[inverse.reshape(-1)].reshape(-1, 3)
    gid = group.GetResourceID()
    obj.SetAllTriangleProperties([Lib3MF.TriangleProperties(gid, tri3(*c)) for c in corner_ids.tolist()])
    obj.SetObjectLevelProperty(gid, ids[0])
    model.AddBuildItem(obj, wrapper.GetIdentityTransform())
    model.QueryWriter("3mf").WriteToFile(str(path))
    return path


# --------------------------------------------------------------------------------------------- gores


@dataclass(frozen=True)
class Gores:
    """The sphere's surface cut into `n` gores of equal longitude, in the sinusoidal projection.

    Gore k (0-based; printed as k + 1) spans longitudes [k, k + 1) · 2π / n. Gore coordinates are mm:
    x east of the gore's central meridian, y north of the equator.
    """

    n: int
    radius_mm: float

    @property
    def width_mm(self) -> float:
        """Width at the equator."""
        return 2.0 * math.pi * self.radius_mm / self.n

    @property
    def height_mm(self) -> float:
        """Pole to pole: half a meridian."""
        return math.pi * self.radius_mm

    def centre_lon(self, k: np.ndarray | int) -> np.ndarray:
        """Longitude of gore k's central meridian, rad."""
        return (np.asarray(k, dtype=np.float64) + 0.5) * 2.0 * math.pi / self.n

    def half_width_mm(self, y_mm: np.ndarray) -> np.ndarray:
        """Half the gore's width at height y (0 beyond the poles)."""
        lat = np.clip(np.asarray(y_mm, dtype=np.float64) / self.radius_mm, -math.pi / 2, math.pi / 2)
        return math.pi * self.radius_mm / self.n * np.cos(lat)

    def to_sphere(self, k: np.ndarray | int, x_mm: np.ndarray, y_mm: np.ndarray) -> np.ndarray:
        """Gore point -> unit direction in the sphere's frame, (..., 3)."""
        lat = np.clip(np.asarray(y_mm, dtype=np.float64) / self.radius_mm, -math.pi / 2, math.pi / 2)
        cos_lat = np.maximum(np.cos(lat), 1e-12)
        lon = self.centre_lon(k) + np.asarray(x_mm, dtype=np.float64) / (self.radius_mm * cos_lat)
        return np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], axis=-1)

    def from_sphere(self, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit directions (..., 3) -> (gore k, x_mm, y_mm) of the gore that holds each."""
        d = np.asarray(directions, dtype=np.float64)
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        lat = np.arcsin(np.clip(d[..., 2], -1.0, 1.0))
        lon = np.mod(np.arctan2(d[..., 1], d[..., 0]), 2.0 * math.pi)
        k = np.minimum(np.floor(lon / (2.0 * math.pi / self.n)).astype(np.int64), self.n - 1)
        x = self.radius_mm * (lon - self.centre_lon(k)) * np.cos(lat)
        return k, x, self.radius_mm * lat


def gore_raster(
    texels: np.ndarray, gores: Gores, k: int, dpi: float, bleed_mm: float = BLEED_MM
) -> tuple[np.ndarray, float, float]:
    """Gore k as an RGBA image at `dpi`: the texel under each pixel's centre (nearest), alpha 0 outside.

    The image spans x in [−w/2 − bleed, w/2 + bleed] (w the equator width), y from the north pole down
    to the south pole; pixel (i, j)'s centre is at x = x0 + (j + ½) p, y = y0 − (i + ½) p (p = 25.4 / dpi
    mm). Colour reaches `bleed_mm` past each edge (the neighbouring gore's texels, so a slightly wide
    cut shows the right colour).

    Returns:
        rgba (rows, cols, 4) uint8, x0_mm, y0_mm (the image's top-left corner in gore coordinates).
    """
    p = MM_PER_INCH / dpi
    x0, y0 = -gores.width_mm / 2 - bleed_mm, gores.height_mm / 2
    cols = math.ceil((gores.width_mm + 2 * bleed_mm) / p)
    rows = math.ceil(gores.height_mm / p)
    x = x0 + (np.arange(cols) + 0.5) * p
    y = y0 - (np.arange(rows) + 0.5) * p
    xx, yy = np.meshgrid(x, y)
    inside = (np.abs(xx) <= gores.half_width_mm(yy) + bleed_mm) & (np.abs(yy) <= gores.height_mm / 2)
    rc = equirect_texel(gores.to_sphere(k, xx, yy), texels.shape[:2])
    rgba = np.zeros((rows, cols, 4), np.uint8)
    rgba[..., :3] = texels[rc[..., 0], rc[..., 1]]
    rgba[..., 3] = np.where(inside, 255, 0)
    return rgba, x0, y0


def colour_palette(texels: np.ndarray, n: int = 8) -> list[tuple[tuple[int, int, int], float, bool]]:
    """The patch's colours for the colour-check strip, most frequent first.

    Returns:
        (rgb, share of the texels, exact) per colour: the distinct 8-bit colours when there are at most
        `n`, else a median-cut palette of `n` (Pillow), whose entries are cluster means (exact False).
    """
    flat = texels.reshape(-1, 3)
    colours, counts = np.unique(flat, axis=0, return_counts=True)
    if len(colours) <= n:
        order = np.argsort(-counts, kind="stable")
        return [(tuple(int(c) for c in colours[i]), float(counts[i] / len(flat)), True) for i in order]
    quant = Image.fromarray(texels, mode="RGB").quantize(colors=n, method=Image.Quantize.MEDIANCUT)
    palette = quant.getpalette()
    used = sorted(quant.getcolors(), key=lambda c: -c[0])
    return [(tuple(palette[3 * i : 3 * i + 3]), count / len(flat), False) for count, i in used]


@dataclass(frozen=True)
class GorePlacement:
    """Where gore k lies: page index and the gore's centre (equator, central meridian), mm from the top left."""

    k: int
    page: int
    cx_mm: float
    cy_mm: float


@dataclass(frozen=True)
class GoreLayout:
    """Pages of gores on one paper size."""

    paper: str
    page_mm: tuple[float, float]
    tab_mm: float
    placements: list[GorePlacement] = field(default_factory=list)

    @property
    def n_pages(self) -> int:
        """Pages needed."""
        return 1 + max(p.page for p in self.placements)

    def page_point(self, k: int, x_mm: np.ndarray, y_mm: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
        """Gore k's point (x east, y north, mm) -> (page, x, y in mm from the page's top left)."""
        p = self.placements[k]
        return p.page, p.cx_mm + np.asarray(x_mm), p.cy_mm - np.asarray(y_mm)


def tab_width_mm(gores: Gores) -> float:
    """Glue-tab width: a quarter of the gore's width, within [2.5, 6] mm."""
    return float(np.clip(0.25 * gores.width_mm, 2.5, 6.0))


def layout_gores(gores: Gores, paper: str) -> GoreLayout:
    """Rows of gores between the header and the footer, as many per page as fit.

    Raises:
        ValueError: The paper is unknown, or one gore does not fit on it (naming the largest diameter
            that would).
    """
    if paper not in PAPERS:
        raise ValueError(f"Paper {paper!r} is not known. Available: {sorted(PAPERS)}")
    page_w, page_h = PAPERS[paper]
    tab = tab_width_mm(gores)
    cell_w = gores.width_mm + 2 * BLEED_MM + tab + GAP_MM
    cell_h = NORTH_MM + gores.height_mm + LABEL_MM + GAP_MM
    avail_w = page_w - 2 * MARGIN_MM + GAP_MM
    avail_h = page_h - 2 * MARGIN_MM - HEADER_MM - FOOTER_MM + GAP_MM
    if cell_h > avail_h:
        max_d = 2 * (avail_h - NORTH_MM - LABEL_MM - GAP_MM) / math.pi
        raise ValueError(
            f"`diameter_mm`={2 * gores.radius_mm:g} makes gores {gores.height_mm:.0f} mm long, more than "
            f"{paper} holds; the paper wrap on {paper} takes diameters up to {math.floor(max_d)} mm (leave "
            "`pdf` out of `formats` for a larger printed model)."
        )
    # With n >= 4 gores a gore is at most half as wide as it is long: the length is what must fit.
    per_row = int(avail_w // cell_w)
    rows = int(avail_h // cell_h)
    placements = []
    top = MARGIN_MM + HEADER_MM
    for k in range(gores.n):
        page, slot = divmod(k, per_row * rows)
        row, col = divmod(slot, per_row)
        cx = MARGIN_MM + col * cell_w + BLEED_MM + gores.width_mm / 2
        cy = top + row * cell_h + NORTH_MM + gores.height_mm / 2
        placements.append(GorePlacement(k, page, cx, cy))
    return GoreLayout(paper, (page_w, page_h), tab, placements)


def _srgb_profile():
    from fpdf.output import PDFICCProfile
    from PIL import ImageCms

    icc = ImageCms.ImageCmsProfile(ImageCms.createProfile("sRGB")).tobytes()
    return PDFICCProfile(contents=icc, n=3, alternate="DeviceRGB")


def _tab_outline(gores: Gores, tab_mm: float, n: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """The east edge where the tab is attached (fold) and the tab's outer edge, gore coords (n, 2) each."""
    lat_max = math.radians(TAB_MAX_LAT_DEG)
    lat = np.linspace(-lat_max, lat_max, n)
    y = gores.radius_mm * lat
    x = gores.half_width_mm(y)
    # Outward normal of the edge x(y) = (πR/n) cos(y/R): the tangent (dx/dy, 1) turned clockwise.
    dxdy = -math.pi / gores.n * np.sin(lat)
    norm = np.hypot(1.0, dxdy)
    taper = np.clip((lat_max - np.abs(lat)) / math.radians(12.0), 0.0, 1.0)  # chamfered ends
    off = tab_mm * taper
    fold = np.stack([x, y], axis=1)
    outer = np.stack([x + off / norm, y - off * dxdy / norm], axis=1)
    return fold, outer


def _edge(gores: Gores, sign: float, lat0: float, lat1: float, n: int = 64) -> np.ndarray:
    lat = np.linspace(lat0, lat1, n)
    y = gores.radius_mm * lat
    return np.stack([sign * gores.half_width_mm(y), y], axis=1)


def write_wrap_pdf(
    path: str | Path,
    texels: np.ndarray,
    gores: Gores,
    paper: str,
    dpi: float,
    title: str,
) -> GoreLayout:
    """The paper wrap on `paper`: gores, glue tabs, numbers, scale bar and colour-check strip (fpdf2).

    Returns:
        The layout used (where each gore's centre lies on which page).
    """
    from fpdf import FPDF
    from fpdf.enums import OutputIntentSubType

    layout = layout_gores(gores, paper)
    page_w, page_h = layout.page_mm
    pdf = FPDF(orientation="portrait", unit="mm", format=(page_w, page_h))
    pdf.set_auto_page_break(False)
    pdf.set_margins(MARGIN_MM, MARGIN_MM)
    pdf.set_title(f"lerobot-uao paper wrap: {title}")
    pdf.set_subject(f"{gores.n} gores of a {2 * gores.radius_mm:g} mm sphere, raster {dpi:g} dpi, {paper}")
    pdf.set_creator("lerobot-uao print")
    pdf.set_keywords(f"lerobot-uao uao gores dpi={dpi:g} diameter_mm={2 * gores.radius_mm:g}")
    pdf.add_output_intent(
        OutputIntentSubType.PDFA,
        output_condition_identifier="sRGB IEC61966-2.1",
        registry_name="http://www.color.org",
        dest_output_profile=_srgb_profile(),
        info="sRGB IEC61966-2.1",
    )
    rasters = [gore_raster(texels, gores, k, dpi) for k in range(gores.n)]
    palette = colour_palette(texels)
    p_mm = MM_PER_INCH / dpi
    fold, outer = _tab_outline(gores, layout.tab_mm)
    lat_tab = math.radians(TAB_MAX_LAT_DEG)
    for page in range(layout.n_pages):
        pdf.add_page()
        _header(pdf, title, gores, dpi, paper, page, layout.n_pages)
        for placement in (p for p in layout.placements if p.page == page):
            k, cx, cy = placement.k, placement.cx_mm, placement.cy_mm

            def to_page(pts: np.ndarray, cx: float = cx, cy: float = cy) -> list[tuple[float, float]]:
                return [(cx + float(x), cy - float(y)) for x, y in pts]

            # The tab first (light grey), then the gore's raster over it, then the lines.
            pdf.set_fill_color(225, 225, 225)
            pdf.polygon(to_page(np.concatenate([fold, outer[::-1]])), style="F")
            rgba, x0, y0 = rasters[k]
            pdf.image(
                Image.fromarray(rgba, mode="RGBA"),
                x=cx + x0,
                y=cy - y0,
                w=rgba.shape[1] * p_mm,
                h=rgba.shape[0] * p_mm,
            )
            pdf.set_draw_color(0, 0, 0)
            pdf.set_line_width(0.2)
            pdf.polyline(to_page(_edge(gores, -1.0, -math.pi / 2, math.pi / 2)))  # west: cut
            pdf.polyline(to_page(_edge(gores, 1.0, lat_tab, math.pi / 2, 16)))  # east beyond the tab: cut
            pdf.polyline(to_page(_edge(gores, 1.0, -math.pi / 2, -lat_tab, 16)))
            pdf.polyline(to_page(outer))  # the tab's outer edge: cut
            with pdf.local_context():
                pdf.set_dash_pattern(dash=1.0, gap=0.8)
                pdf.polyline(to_page(fold))  # fold
            pdf.set_font("helvetica", "B", 9)
            south = cy + gores.height_mm / 2
            pdf.set_xy(cx - 6, south + 0.6)
            pdf.cell(12, 3.5, str(k + 1), align="C")
            pdf.set_font("helvetica", "", 5)
            lon0, lon1 = 360.0 * k / gores.n, 360.0 * (k + 1) / gores.n
            pdf.set_xy(cx - 10, south + 4.0)
            pdf.cell(20, 2.5, f"lon {lon0:g}-{lon1:g} deg", align="C")
            pdf.set_xy(cx - 3, cy - gores.height_mm / 2 - 2.8)
            pdf.cell(6, 2.5, "N", align="C")
        _footer(pdf, page_w, page_h, palette)
    path = Path(path)
    pdf.output(str(path))
    return layout


def _header(pdf, title: str, gores: Gores, dpi: float, paper: str, page: int, n_pages: int) -> None:
    pdf.set_xy(MARGIN_MM, MARGIN_MM)
    pdf.set_font("helvetica", "B", 9)
    pdf.cell(0, 4.5, f"lerobot-uao paper wrap - {title}", new_x="LMARGIN", new_y="NEXT")
    pdf.set_font("helvetica", "", 6.5)
    lines = [
        f"Sphere diameter {2 * gores.radius_mm:g} mm, {gores.n} gores, raster {dpi:g} dpi, {paper.upper()}, "
        f"page {page + 1} of {n_pages}. Print at 100 % (actual size, no fit-to-page): the scale bar "
        f"must measure {SCALE_BAR_MM:g} mm.",
        "Cut the solid lines, fold the dashed ones; glue the grey tab of gore k under gore k+1 "
        f"(gore {gores.n} under gore 1), printed side out. N is the north pole (+z, texture row 0); "
        "gore 1 starts at longitude 0 (+x); longitude grows to the right.",
    ]
    for line in lines:
        pdf.multi_cell(0, 3.0, line, new_x="LMARGIN", new_y="NEXT")


def _footer(pdf, page_w: float, page_h: float, palette) -> None:
    """Row 1: the patch's colours, then the scale bar; row 2: the sRGB references."""
    top = page_h - MARGIN_MM - FOOTER_MM + 1.0
    pdf.set_font("helvetica", "B", 6.5)
    pdf.set_xy(MARGIN_MM, top)
    pdf.cell(
        0,
        3,
        "Colour check: the patch's colours (share of the texture; ~ a palette mean) above sRGB references; "
        "compare them in the robot camera's image, under the workspace's light.",
    )
    pdf.set_font("helvetica", "", 4.5)
    x, y = MARGIN_MM, top + 4.0
    for (r, g, b), share, exact in palette:
        _swatch(pdf, x, y, (r, g, b), f"#{r:02X}{g:02X}{b:02X}", f"{'' if exact else '~'}{share:.0%}")
        x += SWATCH_MM + 2.0
    _scale_bar(pdf, max(x + 6.0, MARGIN_MM + 8 * (SWATCH_MM + 2.0) + 6.0), y + 3.0)
    x, y = MARGIN_MM, y + SWATCH_MM + 6.0
    for name, rgb in SRGB_REFERENCES:
        _swatch(pdf, x, y, rgb, "#{:02X}{:02X}{:02X}".format(*rgb), name)
        x += SWATCH_MM + 2.0


def _swatch(pdf, x: float, y: float, rgb: tuple[int, int, int], label: str, sub: str) -> None:
    pdf.set_fill_color(*rgb)
    pdf.set_draw_color(0, 0, 0)
    pdf.set_line_width(0.1)
    pdf.rect(x, y, SWATCH_MM, SWATCH_MM, style="DF")
    pdf.set_xy(x - 1, y + SWATCH_MM + 0.3)
    pdf.cell(SWATCH_MM + 2, 2, label, align="C")
    pdf.set_xy(x - 1, y + SWATCH_MM + 2.3)
    pdf.cell(SWATCH_MM + 2, 2, sub, align="C")


def _scale_bar(pdf, x: float, y: float) -> None:
    """A 50 mm bar of alternating 10 mm blocks, ticks labelled in mm."""
    pdf.set_draw_color(0, 0, 0)
    pdf.set_line_width(0.15)
    for i in range(int(SCALE_BAR_MM // 10)):
        pdf.set_fill_color(*((0, 0, 0) if i % 2 == 0 else (255, 255, 255)))
        pdf.rect(x + 10 * i, y, 10, 1.6, style="DF")
    pdf.set_font("helvetica", "", 5)
    for i in range(int(SCALE_BAR_MM // 10) + 1):
        pdf.line(x + 10 * i, y - 0.8, x + 10 * i, y + 1.6)
        pdf.set_xy(x + 10 * i - 3, y + 1.9)
        pdf.cell(6, 2, str(10 * i), align="C")
    pdf.set_xy(x + SCALE_BAR_MM + 1.5, y - 0.2)
    pdf.cell(6, 2, "mm")
    pdf.set_xy(x, y + 4.4)
    pdf.cell(SCALE_BAR_MM, 2, f"{SCALE_BAR_MM:g} mm at actual size", align="C")


# ------------------------------------------------------------------------------------------ preview


def preview_spec(obj_path: str | Path, hw: tuple[int, int] = (240, 240)):
    """A MuJoCo spec holding the written OBJ and its PNG, loaded by MuJoCo itself, at the origin (+z up)."""
    import mujoco

    obj_path = Path(obj_path)
    spec = mujoco.MjSpec()
    # The files go in as assets named by their content: MuJoCo caches what it read from a path (keyed by
    # path and modification time), so a print rewritten in place within the same clock tick would
    # otherwise be previewed from the old files.
    obj_bytes = obj_path.read_bytes()
    png_bytes = (obj_path.parent / f"{STEM}.png").read_bytes()
    tag = hashlib.sha256(obj_bytes + png_bytes).hexdigest()[:16]
    spec.assets = {f"{tag}.obj": obj_bytes, f"{tag}.png": png_bytes}
    spec.visual.global_.offheight = max(hw[0], 240)
    spec.visual.global_.offwidth = max(hw[1], 320)
    spec.visual.headlight.ambient = [0.6, 0.6, 0.6]
    spec.visual.headlight.diffuse = [0.4, 0.4, 0.4]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]
    spec.add_texture(name="uao_texture", type=mujoco.mjtTexture.mjTEXTURE_2D, file=f"{tag}.png")
    material = spec.add_material(name="uao_material", rgba=[1, 1, 1, 1], specular=0.0, shininess=0.0)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "uao_texture"
    spec.add_mesh(name="uao_mesh", file=f"{tag}.obj", scale=[1e-3] * 3)  # mm -> m
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="uao_mesh", material="uao_material")
    return spec


def render_model_preview(obj_path: str | Path, hw: tuple[int, int] = (240, 240)) -> np.ndarray:
    """Render the written OBJ (with its texture) in MuJoCo from four views (`render_views`).

    MuJoCo reads the OBJ and its PNG itself (not through trimesh), so the picture shows what another
    program makes of the files: an independent read-back.
    """
    return render_views(preview_spec(obj_path, hw).compile(), hw)


def render_views(model, hw: tuple[int, int] = (240, 240)) -> np.ndarray:
    """A model's mesh at the origin from above (north pole) and from +x, +y, −x at the equator.

    Returns:
        (H, 4 W, 3) uint8, the views side by side.
    """
    import mujoco

    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    radius_m = float(np.abs(model.mesh_vert).max())
    views = []
    with mujoco.Renderer(model, height=hw[0], width=hw[1]) as renderer:
        for azimuth, elevation in ((0.0, -90.0), (180.0, 0.0), (270.0, 0.0), (0.0, 0.0)):
            camera = mujoco.MjvCamera()
            camera.lookat[:] = 0.0
            camera.distance = 4.2 * radius_m
            camera.azimuth, camera.elevation = azimuth, elevation
            renderer.update_scene(data, camera=camera)
            views.append(renderer.render().copy())
    return np.concatenate(views, axis=1)


# -------------------------------------------------------------------------------------------- files


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _write_model(fmt: str, out: Path, mesh: SphereMesh, image: Image.Image, title: str) -> list[Path]:
    if fmt == "glb":
        return [write_glb(out / f"{STEM}.glb", mesh, image)]
    if fmt == "obj":
        return write_obj(out, mesh, image)
    return [write_3mf(out / f"{STEM}.3mf", mesh, image, title)]


# Output format -> what it writes. `pdf` is the paper wrap (one PDF per paper size).
FORMATS: dict[str, str] = {
    "glb": "sphere.glb: glTF 2.0 binary, metres (trimesh)",
    "obj": "sphere.obj + .mtl + .png, mm, and sphere_obj.zip (trimesh)",
    "3mf": "sphere.3mf: 3MF with a texture2d, mm (lib3mf)",
    "pdf": "wrap_<paper>.pdf: the paper wrap, gores at `dpi` (fpdf2)",
}


def check_formats(formats: Sequence[str]) -> list[str]:
    """The formats in `FORMATS` order; an unknown or missing one is a one-line error."""
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise ValueError(f"`formats` has unknown {unknown}. Available: {list(FORMATS)}")
    if not formats:
        raise ValueError(f"`formats` is empty; choose from {list(FORMATS)}.")
    return [f for f in FORMATS if f in formats]


def write_print_files(
    patch: Patch,
    out_dir: str | Path,
    diameter_mm: float | None = None,
    formats: Sequence[str] = tuple(FORMATS),
    papers: Sequence[str] = ("a4", "letter"),
    n_gores: int = 12,
    dpi: float = 300.0,
    n_lat: int = DEFAULT_N_LAT,
    title: str | None = None,
    provenance: dict[str, Any] | None = None,
    preview: bool = True,
    on_file: Callable[[Path], None] | None = None,
) -> list[Path]:
    """Write the 3D model(s), the paper wrap(s), a preview and `print.json` for `patch` into `out_dir`.

    Args:
        patch: The patch.
        out_dir: The output directory (created).
        diameter_mm: Physical diameter (default: the patch's radius x 2, in mm).
        formats: Any of `FORMATS`.
        papers: Paper sizes of the wrap (`PAPERS`).
        n_gores: Gores of the wrap (>= 4).
        dpi: Raster resolution of the gores (in [72, 1200]).
        n_lat: Rings of the mesh (longitudes: 2 n_lat).
        title: Named in the files (default: the patch's content hash).
        provenance: Where the patch came from (`ResolvedPatch.provenance`), recorded in print.json.
        preview: Render `preview.png` from the written OBJ with MuJoCo (needs `obj`).
        on_file: Called with each file written.

    Returns:
        The files written.

    Raises:
        ValueError: A bad argument (one line naming it), or a wrap that does not fit the paper.
    """
    diameter_mm = 2000.0 * patch.radius_m if diameter_mm is None else diameter_mm
    if (
        isinstance(diameter_mm, bool)
        or not isinstance(diameter_mm, int | float)
        or not (0.0 < float(diameter_mm) <= 1000.0)
    ):
        raise ValueError(f"`diameter_mm` must be in (0, 1000] mm, got {diameter_mm!r}.")
    formats = check_formats(formats)
    if "pdf" in formats:
        unknown = [p for p in papers if p not in PAPERS]
        if unknown or not papers:
            raise ValueError(f"`papers` must name some of {sorted(PAPERS)}, got {list(papers)!r}.")
        if int(n_gores) != n_gores or not 4 <= n_gores <= 72:
            raise ValueError(f"`n_gores` must be an integer in [4, 72], got {n_gores!r}.")
        if not 72 <= dpi <= 1200:
            raise ValueError(f"`dpi` must be in [72, 1200], got {dpi!r}.")
    if preview and "obj" not in formats:
        raise ValueError("`preview` renders the written OBJ: add `obj` to `formats` or pass --preview=false.")
    diameter_mm = float(diameter_mm)
    title = title or f"patch {patch.content_hash[:12]}"
    gores = Gores(int(n_gores), diameter_mm / 2)
    if "pdf" in formats:
        for paper in papers:
            layout_gores(gores, paper)  # a wrap that does not fit fails before anything is written
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    texels = texture_u8(patch)
    image = texture_image(texels)
    mesh = sphere_mesh(diameter_mm, n_lat)
    written: list[Path] = []

    def done(paths: list[Path]) -> None:
        for path in paths:
            written.append(path)
            if on_file is not None:
                on_file(path)

    for fmt in formats:
        if fmt == "pdf":
            for paper in papers:
                path = out / f"wrap_{paper}.pdf"
                write_wrap_pdf(path, texels, gores, paper, dpi, title)
                done([path])
        else:
            done(_write_model(fmt, out, mesh, image, title))
    if preview:
        path = out / "preview.png"
        Image.fromarray(render_model_preview(out / f"{STEM}.obj")).save(path)
        done([path])
    manifest = {
        "format": "lerobot-uao-print",
        "version": "1",
        "title": title,
        "patch": {
            "content_hash": patch.content_hash,
            "texture_hw": list(patch.texture_hw),
            "radius_m": patch.radius_m,
            **({"provenance": provenance} if provenance else {}),
        },
        "diameter_mm": diameter_mm,
        "convention": "equirectangular: texel row 0 = north pole (+z), column 0 = longitude 0 (+x), "
        "longitude counter-clockwise about +z; 8-bit texels round(255 x)",
        "mesh": {
            "n_lat": n_lat,
            "n_lon": 2 * n_lat,
            "vertices": len(mesh.vertices_mm),
            "faces": len(mesh.faces),
        },
        "texture_image_px": list(image.size[::-1]),
        "wrap": {"n_gores": gores.n, "dpi": dpi, "papers": list(papers)} if "pdf" in formats else None,
        "files": {p.name: _sha256(p) for p in written},
    }
    path = out / "print.json"
    path.write_text(json.dumps(manifest, indent=2) + "\n")
    done([path])
    return written
