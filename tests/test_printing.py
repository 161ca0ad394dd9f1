"""`lerobot_uao.printing`: the printed sphere keeps the env's texture mapping, and the files load back."""

import locale
import math

import mujoco
import numpy as np
import pytest
import trimesh
from PIL import Image

from lerobot_uao.envs.scene import equirect_texel, uv_sphere
from lerobot_uao.patch import Patch
from lerobot_uao.printing import (
    MM_PER_INCH,
    PAPERS,
    STEM,
    Z_UP_TO_Y_UP,
    Gores,
    colour_palette,
    gore_raster,
    layout_gores,
    preserved_locale,
    preview_spec,
    render_views,
    sphere_mesh,
    texture_image,
    texture_u8,
    uv_texel,
    write_3mf,
    write_glb,
    write_obj,
    write_print_files,
    write_wrap_pdf,
)

# 13 x 21 texels: no vertex of a 16-ring mesh lies on a texel boundary (13 i / 16 and 21 j / 32 are
# never integers inside), so "the texel a vertex's UV samples" is defined exactly, float32 or not.
HW = (13, 21)
N_LAT = 16


def coded_patch(hw=HW) -> Patch:
    """A texture whose every texel has its own colour: red = 19 row, green = 12 column."""
    h, w = hw
    tex = np.zeros((h, w, 3), np.float32)
    tex[..., 0] = (19 * np.arange(h))[:, None] / 255.0
    tex[..., 1] = (12 * np.arange(w))[None, :] / 255.0
    tex[..., 2] = 77 / 255.0
    return Patch(tex)


def decode(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) colours of `coded_patch` -> (..., 2) (row, column)."""
    rgb = np.asarray(rgb, np.int64)
    return np.stack([rgb[..., 0] // 19, rgb[..., 1] // 12], axis=-1)


def sample_gl(image: Image.Image, uv_gl: np.ndarray) -> np.ndarray:
    """Nearest pixel of `image` at OpenGL-style UVs (v up from the lower left), as OBJ and 3MF store them."""
    px = np.asarray(image.convert("RGB"))
    h, w = px.shape[:2]
    rows = np.clip(np.floor((1.0 - uv_gl[:, 1]) * h), 0, h - 1).astype(int)
    cols = np.mod(np.floor(uv_gl[:, 0] * w), w).astype(int)
    return px[rows, cols]


def check_vertices(directions: np.ndarray, texel: np.ndarray) -> None:
    """Each vertex samples the texel the env shows in its direction (the row only at the poles)."""
    expected = equirect_texel(directions, HW)
    unit = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    pole = np.abs(unit[:, 2]) > 1 - 1e-6
    assert pole.sum() >= 2 and (~pole).sum() > 100
    np.testing.assert_array_equal(texel[~pole], expected[~pole])
    np.testing.assert_array_equal(texel[pole, 0], expected[pole, 0])


# ------------------------------------------------------------------------------------ the mapping


@pytest.mark.parametrize("hw", [(24, 48), (128, 128), (13, 21), (1, 1)])
def test_equirect_texel_is_the_env_meshs_mapping(hw):
    # The env's own sphere (the mesh MuJoCo renders): each corner's texcoord and its vertex's direction
    # name the same texel (rows only at the poles).
    verts, faces, tex, face_tex = uv_sphere()
    directions, uv = verts[faces.reshape(-1)], tex[face_tex.reshape(-1)]
    expected = equirect_texel(directions, hw)
    got = uv_texel(uv, hw)
    pole = np.abs(directions[:, 2]) > 1 - 1e-9
    np.testing.assert_array_equal(got[~pole], expected[~pole])
    np.testing.assert_array_equal(got[pole, 0], expected[pole, 0])


def test_equirect_texel_conventions():
    hw = (4, 8)
    # Row 0 at the north pole, last row at the south pole; column 0 at +x; +y is a quarter turn on.
    np.testing.assert_array_equal(equirect_texel(np.array([0.0, 0, 1]), hw), [0, 0])
    np.testing.assert_array_equal(equirect_texel(np.array([0.0, 0, -1]), hw), [3, 0])
    np.testing.assert_array_equal(equirect_texel(np.array([1.0, 0.01, 0.01]), hw), [1, 0])
    np.testing.assert_array_equal(equirect_texel(np.array([-0.01, 1.0, -0.01]), hw), [2, 2])
    np.testing.assert_array_equal(equirect_texel(np.array([0.01, -1.0, 0.3]), hw), [1, 6])


def test_printed_mesh_is_the_envs_uv_sphere_scaled():
    mesh = sphere_mesh(60.0, n_lat=24)
    verts, faces, tex, face_tex = uv_sphere(24, 48)
    np.testing.assert_allclose(mesh.vertices_mm, verts * 30.0)
    np.testing.assert_array_equal(mesh.faces, faces)
    np.testing.assert_array_equal(mesh.corner_uv, tex[face_tex])
    v, f, uv = mesh.split()
    # Splitting keeps every corner's position and UV.
    np.testing.assert_allclose(v[f].reshape(-1, 3), mesh.vertices_mm[mesh.faces].reshape(-1, 3))
    np.testing.assert_array_equal(uv[f].reshape(-1, 2), mesh.corner_uv.reshape(-1, 2))


# ------------------------------------------------------------------------------------ 3D files


def test_glb_loads_back_with_the_envs_texels_at_every_vertex(tmp_path):
    patch = coded_patch()
    image = texture_image(texture_u8(patch))
    path = write_glb(tmp_path / "s.glb", sphere_mesh(60.0, N_LAT), image)
    scene = trimesh.load(path)
    assert isinstance(scene, trimesh.Scene)
    transform, geom_name = scene.graph["uao"]
    np.testing.assert_allclose(transform, Z_UP_TO_Y_UP, atol=1e-7)  # north (+z) shown as glTF's +y up
    mesh = scene.geometry[geom_name]
    np.testing.assert_allclose(np.linalg.norm(mesh.vertices, axis=1), 0.030, rtol=1e-6)  # metres
    loaded = mesh.visual.material.baseColorTexture
    assert loaded.size == image.size == (21 * 49, 13 * 49)  # each texel 49 x 49 pixels
    assert mesh.visual.material.metallicFactor == 0.0
    check_vertices(np.asarray(mesh.vertices), decode(sample_gl(loaded, np.asarray(mesh.visual.uv))))


def test_obj_loads_back_with_the_envs_texels_and_merges_watertight(tmp_path):
    patch = coded_patch()
    files = write_obj(tmp_path, sphere_mesh(60.0, N_LAT), texture_image(texture_u8(patch)))
    assert [p.name for p in files] == [f"{STEM}.obj", f"{STEM}.mtl", f"{STEM}.png", f"{STEM}_obj.zip"]
    mesh = trimesh.load(tmp_path / f"{STEM}.obj", process=False)
    np.testing.assert_allclose(np.linalg.norm(mesh.vertices, axis=1), 30.0, rtol=1e-6)  # mm
    image = mesh.visual.material.image
    assert image is not None
    check_vertices(np.asarray(mesh.vertices), decode(sample_gl(image, np.asarray(mesh.visual.uv))))
    solid = mesh.copy()
    solid.merge_vertices(merge_tex=True, merge_norm=True)
    assert solid.is_watertight and solid.is_winding_consistent
    assert solid.volume == pytest.approx(4 / 3 * math.pi * 30.0**3, rel=0.03)
    assert "map_Kd sphere.png" in (tmp_path / f"{STEM}.mtl").read_text()
    import zipfile

    assert sorted(zipfile.ZipFile(files[-1]).namelist()) == ["sphere.mtl", "sphere.obj", "sphere.png"]


def test_3mf_loads_back_textured_watertight_in_mm(tmp_path):
    import lib3mf
    from lib3mf import Lib3MF

    patch = coded_patch()
    before = locale.setlocale(locale.LC_ALL)
    path = write_3mf(tmp_path / "s.3mf", sphere_mesh(60.0, N_LAT), texture_image(texture_u8(patch)))
    assert locale.setlocale(locale.LC_ALL) == before  # lib3mf's "C" locale does not leak out
    model = lib3mf.get_wrapper().CreateModel()
    with preserved_locale():
        model.QueryReader("3mf").ReadFromFile(str(path))
    assert model.GetUnit() == Lib3MF.ModelUnit.MilliMeter
    objects = model.GetMeshObjects()
    assert objects.MoveNext()
    obj = objects.GetCurrentMeshObject()
    verts = np.array([list(v.Coordinates) for v in obj.GetVertices()])
    tris = np.array([list(t.Indices) for t in obj.GetTriangleIndices()])
    np.testing.assert_allclose(np.linalg.norm(verts, axis=1), 30.0, rtol=1e-6)
    groups = model.GetTexture2DGroups()
    assert groups.MoveNext()
    group = groups.GetCurrentTexture2DGroup()
    texture = group.GetTexture2D()
    assert texture.GetFilter() == Lib3MF.TextureFilter.Nearest
    image = Image.open(__import__("io").BytesIO(bytes(texture.GetAttachment().WriteToBuffer())))
    corner_uv, corner_dir = [], []
    for i, tri in enumerate(tris):
        props = obj.GetTriangleProperties(i)
        assert props.ResourceID == group.GetResourceID()
        for c in range(3):
            coord = group.GetTex2Coord(props.PropertyIDs[c])
            corner_uv.append((coord.U, coord.V))
            corner_dir.append(verts[tri[c]])
    check_vertices(np.array(corner_dir), decode(sample_gl(image, np.array(corner_uv))))
    # Unique vertices: watertight as written (trimesh reads the geometry of 3MF too).
    solid = trimesh.load(path, force="mesh")
    assert solid.is_watertight and len(solid.vertices) == len(verts)


def test_default_mesh_uvs_agree_with_the_envs_mapping_to_a_ten_thousandth_of_a_texel(tmp_path):
    # The default print (64 rings, a 128 x 128 texture) puts ring vertices on texel boundaries; there the
    # continuous texel coordinates agree (float32 GLB storage included).
    image = texture_image(texture_u8(Patch.random(seed=0)))
    scene = trimesh.load(write_glb(tmp_path / "s.glb", sphere_mesh(60.0), image))
    mesh = next(iter(scene.geometry.values()))
    d = np.asarray(mesh.vertices, np.float64)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    theta, phi = np.arccos(np.clip(d[:, 2], -1, 1)), np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * np.pi)
    uv = np.asarray(mesh.visual.uv, np.float64)
    away = np.abs(d[:, 2]) < 1 - 1e-9
    np.testing.assert_allclose((1 - uv[:, 1]) * 128, theta / np.pi * 128, atol=1e-4)
    du = np.abs(uv[away, 0] * 128 - phi[away] / (2 * np.pi) * 128)
    assert np.all(np.minimum(du, 128 - du) < 1e-4)


def test_mujoco_renders_the_written_obj_like_the_envs_sphere(tmp_path):
    # MuJoCo reads the OBJ and PNG itself; the env's sphere (its mesh, its texture upload) seen from the
    # same four views looks the same. A flipped row order or mirrored longitude would not.
    rng = np.random.default_rng(0)
    texels = rng.choice([0, 255], size=(6, 12, 3)).astype(np.uint8)
    patch = Patch(texels.astype(np.float32) / 255.0)
    write_obj(tmp_path, sphere_mesh(60.0, 32), texture_image(texture_u8(patch)))
    printed = render_views(preview_spec(tmp_path / f"{STEM}.obj", (96, 96)).compile(), (96, 96))

    env = mujoco.MjSpec()
    env.visual.global_.offheight, env.visual.global_.offwidth = 240, 320
    env.visual.headlight.ambient = [0.6, 0.6, 0.6]
    env.visual.headlight.diffuse = [0.4, 0.4, 0.4]
    env.visual.headlight.specular = [0.0, 0.0, 0.0]
    # The env's mapping at the print's texture resolution: MuJoCo filters a 6 x 12 texture bilinearly,
    # the print's is the same texels repeated (sharp edges); the mapping is what is compared.
    image = np.asarray(texture_image(texels))
    env.add_texture(
        name="t",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT,
        width=image.shape[1],
        height=image.shape[0],
        nchannel=3,
    )
    mat = env.add_material(name="m", rgba=[1, 1, 1, 1], specular=0.0, shininess=0.0)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "t"
    verts, faces, tex, face_tex = uv_sphere()
    env.add_mesh(
        name="s",
        uservert=(verts * 0.03).ravel().tolist(),
        userface=faces.ravel().tolist(),
        usertexcoord=tex.ravel().tolist(),
        userfacetexcoord=face_tex.ravel().tolist(),
    )
    env.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="s", material="m")
    model = env.compile()
    model.tex_data[:] = image.reshape(-1)  # row-major from row 0, as AlohaUAOEnv.set_texture uploads it
    reference = render_views(model, (96, 96))
    differs = np.abs(printed.astype(int) - reference.astype(int)).max(axis=-1) > 60
    on_sphere = reference.max(axis=-1) > 20
    assert on_sphere.sum() > 4 * 1500
    assert differs[on_sphere].mean() < 0.06, differs[on_sphere].mean()
    # The same check fails for a mirrored print: the comparison can tell.
    mirrored = Patch(texels[:, ::-1].astype(np.float32) / 255.0)
    write_obj(tmp_path, sphere_mesh(60.0, 32), texture_image(texture_u8(mirrored)))
    wrong = render_views(preview_spec(tmp_path / f"{STEM}.obj", (96, 96)).compile(), (96, 96))
    assert (np.abs(wrong.astype(int) - reference.astype(int)).max(axis=-1) > 60)[on_sphere].mean() > 0.2


# ------------------------------------------------------------------------------------ the paper wrap


@pytest.mark.parametrize("n", [4, 12, 17])
def test_gore_maps_are_inverse(n):
    gores = Gores(n, 30.0)
    rng = np.random.default_rng(n)
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    k, x, y = gores.from_sphere(d)
    assert np.all(np.abs(x) <= gores.half_width_mm(y) + 1e-9)  # every point lands inside its gore
    np.testing.assert_allclose(gores.to_sphere(k, x, y), d, atol=1e-9)
    # The gore's length is the meridian's, its width the parallel's share.
    assert gores.height_mm == pytest.approx(math.pi * 30.0)
    assert 2 * gores.half_width_mm(0.0) == pytest.approx(2 * math.pi * 30.0 / n)


@pytest.mark.parametrize("paper", sorted(PAPERS))
def test_a_point_of_every_gore_maps_back_to_its_texel(paper):
    texels = texture_u8(coded_patch())
    gores, dpi = Gores(12, 30.0), 200.0
    layout = layout_gores(gores, paper)
    rng = np.random.default_rng(1)
    p_mm = MM_PER_INCH / dpi
    exact = 0
    for k in range(gores.n):
        rgba, x0, y0 = gore_raster(texels, gores, k, dpi)
        # Points of gore k on the sphere: its longitudes, latitudes short of the poles.
        lon = (k + rng.uniform(0.02, 0.98, 200)) * 2 * np.pi / gores.n
        lat = rng.uniform(-1.45, 1.45, 200)
        d = np.stack([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)], axis=1)
        kk, x, y = gores.from_sphere(d)
        assert np.all(kk == k)
        page, px, py = layout.page_point(k, x, y)
        place = layout.placements[k]
        cols = np.floor((px - (place.cx_mm + x0)) / p_mm).astype(int)
        rows = np.floor((py - (place.cy_mm - y0)) / p_mm).astype(int)
        pixel = rgba[rows, cols]
        assert np.all(pixel[:, 3] == 255)  # printed, inside the cut line
        got, want = decode(pixel[:, :3]), equirect_texel(d, HW)
        drow = np.abs(got[:, 0] - want[:, 0])
        dcol = np.abs(got[:, 1] - want[:, 1])
        dcol = np.minimum(dcol, HW[1] - dcol)
        assert drow.max() <= 1 and dcol.max() <= 1  # within one texel (a pixel's quantization)
        exact += int(np.sum((drow == 0) & (dcol == 0)))
    assert exact >= 0.97 * 200 * gores.n


def test_gore_raster_is_transparent_outside_the_gore():
    gores = Gores(8, 20.0)
    rgba, x0, y0 = gore_raster(texture_u8(coded_patch()), gores, 3, 150.0, bleed_mm=0.0)
    p = MM_PER_INCH / 150.0
    assert rgba.shape[1] == math.ceil(gores.width_mm / p) and rgba.shape[0] == math.ceil(gores.height_mm / p)
    # Area printed ~ the gore's area, 4 pi R^2 / n.
    area = (rgba[..., 3] == 255).sum() * p * p
    assert area == pytest.approx(4 * math.pi * 20.0**2 / 8, rel=0.02)


def test_colour_palette_exact_and_median_cut():
    red = texture_u8(Patch(np.array([[[1.0, 0.0, 0.0]]], np.float32)))
    assert colour_palette(red) == [((255, 0, 0), 1.0, True)]
    two = np.zeros((4, 4, 3), np.uint8)
    two[:1] = 200
    assert colour_palette(two) == [((0, 0, 0), 0.75, True), ((200, 200, 200), 0.25, True)]
    noisy = texture_u8(Patch.random(seed=0))
    palette = colour_palette(noisy, n=8)
    assert len(palette) == 8 and not any(exact for *_, exact in palette)
    assert sum(share for _, share, _ in palette) == pytest.approx(1.0)


def test_wrap_pdf_parses_back_with_gores_where_the_layout_puts_them(tmp_path):
    from pypdf import PdfReader

    texels = texture_u8(coded_patch())
    gores, dpi = Gores(12, 30.0), 150.0
    rasters = [gore_raster(texels, gores, k, dpi) for k in range(12)]
    for paper, (w_mm, h_mm) in PAPERS.items():
        path = tmp_path / f"{paper}.pdf"
        layout = write_wrap_pdf(path, texels, gores, paper, dpi, "test")
        reader = PdfReader(path)
        assert len(reader.pages) == layout.n_pages == 1
        page = reader.pages[0]
        assert float(page.mediabox.width) == pytest.approx(w_mm / MM_PER_INCH * 72, abs=0.01)
        assert float(page.mediabox.height) == pytest.approx(h_mm / MM_PER_INCH * 72, abs=0.01)
        text = page.extract_text()
        assert "scale bar" in text and f"raster {dpi:g} dpi" in text and "#FF00FF" in text
        assert all(f"lon {360 * k // 12}-{360 * (k + 1) // 12} deg" in text for k in range(12))
        # Every gore's image is placed at its layout position, at its exact physical size.
        placed = []

        def visit(op, args, cm, tm, placed=placed):
            if op == b"Do":
                placed.append([float(v) for v in cm])

        page.extract_text(visitor_operand_before=visit)
        assert len(placed) == 12
        p_mm = MM_PER_INCH / dpi
        pt = 72 / MM_PER_INCH
        for k, cm in enumerate(sorted(placed, key=lambda m: (-round(m[5] + m[3]), m[4]))):
            rgba, x0, y0 = rasters[k]
            place = layout.placements[k]
            assert cm[0] == pytest.approx(rgba.shape[1] * p_mm * pt, abs=0.01)
            assert cm[3] == pytest.approx(rgba.shape[0] * p_mm * pt, abs=0.01)
            assert cm[4] == pytest.approx((place.cx_mm + x0) * pt, abs=0.01)
            assert cm[5] + cm[3] == pytest.approx((h_mm - (place.cy_mm - y0)) * pt, abs=0.01)
        # The images are the rasters, pixel for pixel (colour and the cut-out's alpha).
        images = sorted((img.image for img in page.images), key=lambda im: im.size)
        assert [im.size for im in images] == sorted(r[0].shape[1::-1] for r in rasters)
        decoded = np.asarray(images[0].convert("RGBA"))
        candidates = [r[0] for r in rasters if r[0].shape[1::-1] == images[0].size]
        assert any(np.array_equal(decoded, c) for c in candidates)
        info = reader.metadata
        assert f"dpi={dpi:g}" in info["/Keywords"] and "lerobot-uao" in info["/Creator"]
        assert "/OutputIntents" in reader.trailer["/Root"]


def test_wrap_that_does_not_fit_is_one_line():
    with pytest.raises(ValueError, match=r"`diameter_mm`=200 .* a4 takes diameters up to \d+ mm"):
        layout_gores(Gores(12, 100.0), "a4")
    with pytest.raises(ValueError, match=r"Paper 'a3' is not known"):
        layout_gores(Gores(12, 30.0), "a3")


# ------------------------------------------------------------------------------------ the whole job


def test_write_print_files_writes_everything_and_records_it(tmp_path):
    import hashlib
    import json

    patch = coded_patch()
    files = write_print_files(patch, tmp_path / "out", n_lat=N_LAT, dpi=100.0, title="coded")
    names = sorted(p.name for p in files)
    assert names == sorted(
        [
            "sphere.glb",
            "sphere.obj",
            "sphere.mtl",
            "sphere.png",
            "sphere_obj.zip",
            "sphere.3mf",
            "wrap_a4.pdf",
            "wrap_letter.pdf",
            "preview.png",
            "print.json",
        ]
    )
    manifest = json.loads((tmp_path / "out" / "print.json").read_text())
    assert manifest["diameter_mm"] == 60.0 and manifest["patch"]["content_hash"] == patch.content_hash
    for name, digest in manifest["files"].items():
        assert hashlib.sha256((tmp_path / "out" / name).read_bytes()).hexdigest() == digest
    preview = np.asarray(Image.open(tmp_path / "out" / "preview.png"))
    assert preview.shape == (240, 960, 3) and preview.max() > 100


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"diameter_mm": 0.0}, r"`diameter_mm` must be in \(0, 1000\] mm, got 0.0"),
        ({"diameter_mm": -5}, r"`diameter_mm` must be in \(0, 1000\] mm, got -5"),
        ({"diameter_mm": float("nan")}, r"`diameter_mm` must be in"),
        ({"formats": ["stl"]}, r"`formats` has unknown \['stl'\]. Available: \['glb', 'obj', '3mf', 'pdf'\]"),
        ({"formats": []}, r"`formats` is empty"),
        ({"papers": ["a3"]}, r"`papers` must name some of \['a4', 'letter'\]"),
        ({"n_gores": 2}, r"`n_gores` must be an integer in \[4, 72\], got 2"),
        ({"dpi": 10}, r"`dpi` must be in \[72, 1200\], got 10"),
        ({"formats": ["glb"]}, r"`preview` renders the written OBJ"),
    ],
)
def test_bad_arguments_are_one_line_errors(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match) as err:
        write_print_files(coded_patch(), tmp_path / "out", **kwargs)
    assert "\n" not in str(err.value)
    assert not (tmp_path / "out").exists()  # nothing written
