"""The Universal Adversarial Object's texture: a validated value object and its on-disk format.

A `Patch` is a float32 texture of shape (H, W, 3) in [0, 1], the radius of the sphere that carries it
(3 cm by default) and free-form JSON metadata. It is the start and the end of the data flow
(patch -> scene -> victim -> rollout -> objective -> optimizer -> patch), so it imports nothing from the
rest of the package.

A patch directory is also the Hugging Face Hub format (pushed as-is):

    texture.safetensors  one tensor `texture`, float32 (H, W, 3); safetensors metadata
                         {"format": "lerobot-uao-patch", "version": "1"}
    config.json          format, version, radius_m, texture_hw, content_hash, metadata
    texture.png          uint8 preview, round(x * 255); never read back by `Patch.load`

Loading reads only safetensors and JSON (no pickle, no torch), and every problem is a `PatchError`
with a one-line message naming the file and the field.

Example:
    >>> patch = Patch.random(seed=0)
    >>> patch.texture_hw, patch.radius_m, patch.metadata
    ((128, 128), 0.03, {'init': 'random', 'seed': 0})
    >>> out = patch.save(tmp_dir / "uao")  # doctest: +SKIP
    >>> Patch.load(out) == patch  # doctest: +SKIP
    True
"""

from __future__ import annotations

import hashlib
import io
import json
import numbers
import operator
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CONFIG_NAME",
    "DEFAULT_RADIUS_M",
    "DEFAULT_TEXTURE_HW",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MAX_RADIUS_M",
    "PNG_NAME",
    "TEXTURE_KEY",
    "TEXTURE_NAME",
    "Patch",
    "PatchError",
]

# (H, W) of the texture the constructors make unless told otherwise.
DEFAULT_TEXTURE_HW: tuple[int, int] = (128, 128)
# Sphere radius in metres: 3 cm, as in the paper.
DEFAULT_RADIUS_M: float = 0.03
# Upper bound on the radius: beyond 10 cm the "object" covers most of the ALOHA workspace.
MAX_RADIUS_M: float = 0.1

FORMAT_NAME = "lerobot-uao-patch"
FORMAT_VERSION = "1"
TEXTURE_NAME = "texture.safetensors"
CONFIG_NAME = "config.json"
PNG_NAME = "texture.png"
TEXTURE_KEY = "texture"

_CONFIG_KEYS = ("format", "version", "radius_m", "texture_hw", "content_hash", "metadata")
_DIR_CONTENTS = f"a patch directory holds {TEXTURE_NAME} and {CONFIG_NAME} (written by Patch.save)"
# safetensors dtype codes that convert to float32 without surprises.
_FLOAT_DTYPES = {"F16": np.float16, "F32": np.float32, "F64": np.float64}


class PatchError(ValueError):
    """A texture, radius, metadata or patch file is invalid; the message says which and how to fix it."""


@dataclass(frozen=True, eq=False, repr=False)
class Patch:
    """A sphere texture with its radius and metadata, validated on construction.

    The instance is immutable: the texture is a read-only, C-contiguous float32 copy, and fields cannot
    be reassigned. Use `dataclasses.replace(patch, texture=new)` to get a new, validated patch.
    Equality compares the textures exactly (`np.array_equal`), the radius and the metadata.

    Attributes:
        texture: (H, W, 3) float32 RGB in [0, 1]. Any float dtype is accepted and converted; integer
            images are refused (use `Patch.from_png` or divide by 255 yourself).
        radius_m: Sphere radius in metres, in (0, `MAX_RADIUS_M`].
        metadata: Free-form JSON object (str keys; values that survive a JSON round trip unchanged).

    Raises:
        PatchError: If a field is invalid; the message names the field and the value found.
    """

    texture: np.ndarray
    # Sphere radius in metres, in (0, 0.1].
    radius_m: float = DEFAULT_RADIUS_M
    # Free-form JSON object saved in config.json (e.g. the attack run that produced the texture).
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "texture", _validate_texture(self.texture))
        object.__setattr__(self, "radius_m", _validate_radius(self.radius_m))
        object.__setattr__(self, "metadata", _validate_metadata(self.metadata))

    # ----------------------------------------------------------------------------------- constructors

    @classmethod
    def grey(
        cls,
        hw: tuple[int, int] = DEFAULT_TEXTURE_HW,
        radius_m: float = DEFAULT_RADIUS_M,
        metadata: dict[str, Any] | None = None,
    ) -> Patch:
        """A uniform mid-grey (0.5) patch: the usual starting point of an attack.

        Args:
            hw: Texture (H, W) in pixels.
            radius_m: Sphere radius in metres.
            metadata: Extra metadata, merged over `{"init": "grey"}`.

        Returns:
            The grey patch.
        """
        h, w = _validate_hw(hw)
        texture = np.full((h, w, 3), 0.5, dtype=np.float32)
        return cls(texture, radius_m, {"init": "grey", **(metadata or {})})

    @classmethod
    def random(
        cls,
        seed: int,
        hw: tuple[int, int] = DEFAULT_TEXTURE_HW,
        radius_m: float = DEFAULT_RADIUS_M,
        metadata: dict[str, Any] | None = None,
    ) -> Patch:
        """A uniform-noise patch from `np.random.default_rng(seed)`: the "random-texture sphere" control.

        The same seed gives the same texture; the seed is recorded in the metadata.

        Args:
            seed: Non-negative integer seed.
            hw: Texture (H, W) in pixels.
            radius_m: Sphere radius in metres.
            metadata: Extra metadata, merged over `{"init": "random", "seed": seed}`.

        Returns:
            The random patch, values uniform in [0, 1).

        Raises:
            PatchError: If `seed` is not a non-negative integer.
        """
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
            raise PatchError(f"`seed` must be a non-negative integer, got {seed!r}.")
        seed = int(seed)
        h, w = _validate_hw(hw)
        texture = np.random.default_rng(seed).random((h, w, 3), dtype=np.float32)
        return cls(texture, radius_m, {"init": "random", "seed": seed, **(metadata or {})})

    @classmethod
    def from_png(
        cls,
        path: str | os.PathLike[str],
        radius_m: float = DEFAULT_RADIUS_M,
        metadata: dict[str, Any] | None = None,
        hw: tuple[int, int] | None = DEFAULT_TEXTURE_HW,
        resize: bool = False,
    ) -> Patch:
        """A patch from an 8-bit PNG (RGB; RGBA and LA lose their alpha, greyscale is stacked to RGB).

        Args:
            path: The PNG file.
            radius_m: Sphere radius in metres.
            metadata: Extra metadata, merged over `{"init": "png", "source": <file name>}`.
            hw: Expected texture (H, W); `None` keeps the image's own size.
            resize: Resize (Lanczos) to `hw` when the image size differs, instead of raising.

        Returns:
            The patch, texture = pixel / 255.

        Raises:
            PatchError: If the file is missing, not a PNG, not 8-bit, or of another size than `hw`
                while `resize` is false.
        """
        from PIL import Image, UnidentifiedImageError

        path = Path(path)
        if not path.is_file():
            raise PatchError(f"{path}: no such PNG file.")
        try:
            with Image.open(path) as img:
                img.load()
                image_format = img.format
                image = img.copy()
        except (UnidentifiedImageError, OSError) as exc:
            raise PatchError(f"{path}: is not a readable image file ({_one_line(exc)}).") from exc
        if image_format != "PNG":
            raise PatchError(f"{path}: is a {image_format} file, expected PNG; convert it to an 8-bit PNG.")
        if image.mode in ("1", "P"):  # bilevel and palette images expand losslessly to 8 bit
            image = image.convert("RGBA" if "transparency" in image.info else "RGB")
        if image.mode in ("RGBA", "LA"):
            image = image.convert(image.mode[:-1])
        if image.mode not in ("RGB", "L"):
            raise PatchError(
                f"{path}: image mode {image.mode!r} is not supported, expected 8-bit RGB, RGBA or "
                "greyscale; re-save it as an 8-bit RGB PNG."
            )
        if hw is not None:
            h, w = _validate_hw(hw)
            if (image.height, image.width) != (h, w):
                if not resize:
                    raise PatchError(
                        f"{path}: image is {image.height}x{image.width} (HxW), expected `hw`={h}x{w}; "
                        "pass resize=True to resize it or hw=None to keep its size."
                    )
                image = image.resize((w, h), Image.Resampling.LANCZOS)
        pixels = np.asarray(image, dtype=np.uint8)
        if pixels.ndim == 2:
            pixels = np.repeat(pixels[:, :, None], 3, axis=2)
        texture = pixels.astype(np.float32) / np.float32(255.0)
        return cls(texture, radius_m, {"init": "png", "source": path.name, **(metadata or {})})

    def resized(self, hw: tuple[int, int]) -> Patch:
        """This patch with its texture resampled to `hw` by nearest texel (coarse-to-fine attacks).

        Texel (i, j) of the result takes texel (floor(i·H/h), floor(j·W/w)) of this one, so an integer
        upscale (1×1 → 8×8, 8×8 → 128×128) repeats each texel in a block and renders the same sphere
        colours; a downscale keeps every k-th texel. Radius and metadata are kept.

        Example:
            >>> Patch.grey((1, 1)).resized((8, 8)).texture_hw
            (8, 8)
        """
        h, w = _validate_hw(hw)
        src_h, src_w = self.texture_hw
        rows = np.arange(h) * src_h // h
        cols = np.arange(w) * src_w // w
        return Patch(self.texture[rows][:, cols], self.radius_m, dict(self.metadata))

    # ------------------------------------------------------------------------------------- properties

    @property
    def texture_hw(self) -> tuple[int, int]:
        """Texture (H, W) in pixels."""
        return int(self.texture.shape[0]), int(self.texture.shape[1])

    @property
    def content_hash(self) -> str:
        """SHA-256 hex digest of the texture: its shape, then its little-endian float32 bytes.

        Two patches with equal textures have the same hash, whatever their radius or metadata. It is
        stored as `content_hash` in config.json and used as the patch id in evaluation metadata.
        """
        return _texture_hash(self.texture)

    # -------------------------------------------------------------------------------------- conversion

    def to_uint8(self) -> np.ndarray:
        """The texture as (H, W, 3) uint8, round(x * 255): what the renderer uploads to the GPU.

        Returns:
            A new, writable uint8 array.
        """
        return np.rint(self.texture * np.float32(255.0)).astype(np.uint8)

    def to_png(self, path: str | os.PathLike[str]) -> Path:
        """Write the texture as an 8-bit RGB PNG (atomically), whatever the file's suffix.

        Args:
            path: Destination file; its parent directory must exist.

        Returns:
            The path written.
        """
        path = Path(path)
        _atomic_write(path, self._png_bytes())
        return path

    def _png_bytes(self) -> bytes:
        from PIL import Image

        buffer = io.BytesIO()
        Image.fromarray(self.to_uint8()).save(buffer, format="PNG")
        return buffer.getvalue()

    # ----------------------------------------------------------------------------------------- saving

    def save(self, directory: str | os.PathLike[str]) -> Path:
        """Write the patch directory: texture.safetensors, config.json and the texture.png preview.

        The directory is created if needed and other files in it are left alone. Each file is written
        to a temporary file and moved into place with `os.replace`, config.json last, so an
        interrupted save never leaves a half-written file; if it overwrote an older patch and was
        interrupted between the moves, `Patch.load` reports the hash mismatch instead of loading a
        mixed patch.

        Args:
            directory: The patch directory.

        Returns:
            The patch directory.

        Raises:
            PatchError: If `directory` exists and is not a directory, or the metadata was mutated into
                something that is not JSON.
        """
        from safetensors.numpy import save as safetensors_save

        directory = Path(directory)
        if directory.exists() and not directory.is_dir():
            raise PatchError(f"{directory}: exists and is not a directory; choose another patch directory.")
        metadata = _validate_metadata(self.metadata)  # a dict is mutable: check again before writing
        config = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "radius_m": self.radius_m,
            "texture_hw": list(self.texture_hw),
            "content_hash": self.content_hash,
            "metadata": metadata,
        }
        tensor_bytes = safetensors_save(
            {TEXTURE_KEY: np.ascontiguousarray(self.texture)},
            metadata={"format": FORMAT_NAME, "version": FORMAT_VERSION},
        )
        config_bytes = (json.dumps(config, indent=2, allow_nan=False) + "\n").encode("utf-8")
        directory.mkdir(parents=True, exist_ok=True)
        # config.json goes last: it names the texture's hash, so it is the commit point.
        _atomic_write_many(
            [
                (directory / TEXTURE_NAME, tensor_bytes),
                (directory / PNG_NAME, self._png_bytes()),
                (directory / CONFIG_NAME, config_bytes),
            ]
        )
        return directory

    # ---------------------------------------------------------------------------------------- loading

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Patch:
        """Load and validate a patch directory written by `Patch.save`.

        Only safetensors and JSON are read; nothing is unpickled. The PNG preview is ignored.

        Args:
            path: The patch directory, or the texture.safetensors file inside it.

        Returns:
            The patch.

        Raises:
            PatchError: With a one-line message naming the file and the field, if a file is missing,
                texture.safetensors is not a safetensors file or holds a texture of the wrong key,
                dtype, shape or range (or with NaN/inf), config.json is malformed, or the texture's
                hash differs from the one in config.json.
        """
        path = Path(path)
        if path.is_file():
            if path.name != TEXTURE_NAME:
                hint = " (use Patch.from_png for images)" if path.suffix.lower() == ".png" else ""
                raise PatchError(f"{path}: expected a patch directory or its {TEXTURE_NAME}{hint}.")
            directory = path.parent
        elif path.is_dir():
            directory = path
        else:
            raise PatchError(f"{path}: no such patch directory; {_DIR_CONTENTS}.")
        texture_path, config_path = directory / TEXTURE_NAME, directory / CONFIG_NAME
        for required in (texture_path, config_path):
            if not required.is_file():
                raise PatchError(f"{required}: missing; {_DIR_CONTENTS}.")

        config = _read_config(config_path)
        texture = _read_texture(texture_path)
        expected_hw = tuple(config["texture_hw"])
        if texture.shape[:2] != expected_hw:
            raise PatchError(
                f"{texture_path}: `{TEXTURE_KEY}` has shape {texture.shape}, but `texture_hw` in "
                f"{config_path} is {list(expected_hw)}; the patch is corrupt, re-save it with Patch.save."
            )
        found_hash = _texture_hash(texture)
        if found_hash != config["content_hash"]:
            raise PatchError(
                f"{texture_path}: `{TEXTURE_KEY}` hashes to {found_hash[:16]}..., but `content_hash` in "
                f"{config_path} is {config['content_hash'][:16]}...; the patch is corrupt or was edited "
                "by hand, re-save it with Patch.save."
            )
        return cls(texture, config["radius_m"], config["metadata"])

    # --------------------------------------------------------------------------------------- dunders

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Patch):
            return NotImplemented
        return (
            self.radius_m == other.radius_m
            and self.metadata == other.metadata
            and np.array_equal(self.texture, other.texture)
        )

    __hash__ = None  # type: ignore[assignment]  # metadata is a mutable dict: not hashable

    def __repr__(self) -> str:
        return (
            f"Patch(texture_hw={self.texture_hw}, radius_m={self.radius_m!r}, "
            f"content_hash={self.content_hash[:12]!r}, metadata={self.metadata!r})"
        )


# ------------------------------------------------------------------------------------------ validation


def _prefix(source: Path | str | None) -> str:
    return f"{source}: " if source is not None else ""


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _validate_texture(texture: Any, source: Path | str | None = None) -> np.ndarray:
    """Check a texture and return it as a read-only, C-contiguous float32 copy."""
    where = _prefix(source)
    try:
        array = np.asarray(texture)
    except (TypeError, ValueError) as exc:
        raise PatchError(f"{where}`texture` is not an array ({_one_line(exc)}).") from exc
    if array.dtype.kind in "iub":
        raise PatchError(
            f"{where}`texture` has dtype {array.dtype}, expected float32 in [0, 1]; for 8-bit images "
            "use Patch.from_png or divide by 255."
        )
    if array.dtype.kind != "f":
        raise PatchError(f"{where}`texture` has dtype {array.dtype}, expected float32 in [0, 1].")
    if array.ndim != 3 or array.shape[2] != 3 or array.shape[0] < 1 or array.shape[1] < 1:
        raise PatchError(f"{where}`texture` has shape {array.shape}, expected (H, W, 3) with H, W >= 1.")
    # Check finiteness and range in the original dtype: float64 1e300 must not be reported as inf.
    n_nan = int(np.count_nonzero(np.isnan(array)))
    n_inf = int(np.count_nonzero(np.isinf(array)))
    if n_nan or n_inf:
        raise PatchError(
            f"{where}`texture` has {n_nan} NaN and {n_inf} inf values of {array.size}; it must be finite."
        )
    low, high = float(array.min()), float(array.max())
    if low < 0.0 or high > 1.0:
        n_out = int(np.count_nonzero((array < 0.0) | (array > 1.0)))
        raise PatchError(
            f"{where}`texture` values must be in [0, 1], got min {low:.6g}, max {high:.6g} "
            f"({n_out} of {array.size} outside); clip with np.clip(texture, 0, 1)."
        )
    # In [0, 1], float rounding to float32 stays in [0, 1]. Adding 0.0 turns -0.0 into 0.0, so equal
    # textures (np.array_equal) always have equal bytes and hence equal content hashes.
    result = np.ascontiguousarray(array, dtype=np.float32) + np.float32(0.0)
    result.setflags(write=False)
    return result


def _validate_radius(radius_m: Any, source: Path | str | None = None) -> float:
    where = _prefix(source)
    if isinstance(radius_m, bool) or not isinstance(radius_m, numbers.Real):
        raise PatchError(f"{where}`radius_m` must be a number in (0, {MAX_RADIUS_M}], got {radius_m!r}.")
    value = float(radius_m)
    if not (0.0 < value <= MAX_RADIUS_M):  # also false for NaN
        raise PatchError(f"{where}`radius_m` must be in (0, {MAX_RADIUS_M}], got {radius_m!r}.")
    return value


def _validate_metadata(metadata: Any, source: Path | str | None = None) -> dict[str, Any]:
    """Check that metadata is a JSON object that round-trips unchanged; return a deep copy."""
    where = _prefix(source)
    if not isinstance(metadata, dict):
        raise PatchError(f"{where}`metadata` must be a dict (JSON object), got {type(metadata).__name__}.")
    try:
        text = json.dumps(metadata, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise PatchError(f"{where}`metadata` is not JSON-serializable ({_one_line(exc)}).") from exc
    copy = json.loads(text)
    if copy != metadata:
        raise PatchError(
            f"{where}`metadata` changes in a JSON round trip (tuples become lists, non-str keys become "
            "str); use lists and str keys."
        )
    return copy


def _validate_hw(hw: Any) -> tuple[int, int]:
    try:
        values = tuple(hw)
        if len(values) != 2 or any(isinstance(v, bool) for v in values):
            raise TypeError
        h, w = (operator.index(v) for v in values)
    except TypeError as exc:
        raise PatchError(f"`hw` must be two integers (H, W), got {hw!r}.") from exc
    if h < 1 or w < 1:
        raise PatchError(f"`hw` must be two positive integers (H, W), got {hw!r}.")
    return h, w


def _texture_hash(texture: np.ndarray) -> str:
    digest = hashlib.sha256()
    digest.update(json.dumps(list(texture.shape)).encode("ascii"))
    digest.update(np.ascontiguousarray(texture, dtype="<f4").tobytes())
    return digest.hexdigest()


# -------------------------------------------------------------------------------------------- reading


def _read_config(path: Path) -> dict[str, Any]:
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PatchError(f"{path}: is not valid JSON ({_one_line(exc)}).") from exc
    if not isinstance(config, dict):
        raise PatchError(f"{path}: must hold a JSON object, got {type(config).__name__}.")
    if config.get("format") != FORMAT_NAME:
        raise PatchError(f"{path}: `format` is {config.get('format')!r}, expected {FORMAT_NAME!r}.")
    if config.get("version") != FORMAT_VERSION:
        raise PatchError(
            f"{path}: `version` is {config.get('version')!r}, this lerobot-uao reads {FORMAT_VERSION!r}; "
            "upgrade lerobot-uao or re-save the patch."
        )
    missing = [key for key in _CONFIG_KEYS if key not in config]
    if missing:
        raise PatchError(
            f"{path}: missing {', '.join(f'`{k}`' for k in missing)}; expected {list(_CONFIG_KEYS)}."
        )
    unknown = sorted(set(config) - set(_CONFIG_KEYS))
    if unknown:
        raise PatchError(f"{path}: unknown keys {unknown}; expected {list(_CONFIG_KEYS)}.")
    radius_m = _validate_radius(config["radius_m"], path)
    hw = config["texture_hw"]
    if (
        not isinstance(hw, list)
        or len(hw) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in hw)
    ):
        raise PatchError(f"{path}: `texture_hw` must be [H, W] with positive integers, got {hw!r}.")
    content_hash = config["content_hash"]
    if not (
        isinstance(content_hash, str)
        and len(content_hash) == 64
        and all(c in "0123456789abcdef" for c in content_hash)
    ):
        raise PatchError(
            f"{path}: `content_hash` must be a 64-digit lowercase sha256 hex string, got {content_hash!r}."
        )
    metadata = _validate_metadata(config["metadata"], path)
    return {"radius_m": radius_m, "texture_hw": hw, "content_hash": content_hash, "metadata": metadata}


def _read_texture(path: Path) -> np.ndarray:
    """Read and validate the `texture` tensor; never unpickles (safetensors has no code paths for it)."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(path), framework="numpy") as f:
            file_metadata = f.metadata() or {}
            keys = sorted(f.keys())
            if TEXTURE_KEY not in keys:
                raise PatchError(f"{path}: has no `{TEXTURE_KEY}` tensor, found {keys}.")
            if keys != [TEXTURE_KEY]:
                extra = [k for k in keys if k != TEXTURE_KEY]
                raise PatchError(
                    f"{path}: unexpected tensors {extra}; a patch file holds only `{TEXTURE_KEY}`."
                )
            dtype_code = f.get_slice(TEXTURE_KEY).get_dtype()
            if dtype_code not in _FLOAT_DTYPES:
                hint = (
                    "; for 8-bit images use Patch.from_png"
                    if dtype_code[0] in "IU" or dtype_code == "BOOL"
                    else "; convert it to float32"
                )
                raise PatchError(
                    f"{path}: `{TEXTURE_KEY}` has dtype {dtype_code}, expected F32 (float32) in [0, 1]{hint}."
                )
            texture = f.get_tensor(TEXTURE_KEY)
    except SafetensorError as exc:
        raise PatchError(f"{path}: is not a safetensors file ({_one_line(exc)}).") from exc
    except OSError as exc:
        raise PatchError(f"{path}: cannot be read ({_one_line(exc)}).") from exc
    if file_metadata.get("format") != FORMAT_NAME:
        raise PatchError(
            f"{path}: safetensors metadata `format` is {file_metadata.get('format')!r}, "
            f"expected {FORMAT_NAME!r}; save patches with Patch.save."
        )
    if file_metadata.get("version") != FORMAT_VERSION:
        raise PatchError(
            f"{path}: safetensors metadata `version` is {file_metadata.get('version')!r}, this "
            f"lerobot-uao reads {FORMAT_VERSION!r}."
        )
    return _validate_texture(texture, path)


# -------------------------------------------------------------------------------------------- writing


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _current_umask()


def _atomic_write(path: Path, data: bytes) -> None:
    _atomic_write_many([(path, data)])


def _atomic_write_many(files: list[tuple[Path, bytes]]) -> None:
    """Write every file to a temporary sibling first, then `os.replace` them in order.

    Temporary files are removed whatever happens, so a failed write leaves nothing behind.
    """
    temps: list[tuple[Path, Path]] = []
    try:
        for path, data in files:
            fd, temp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            temps.append((Path(temp_name), path))
            os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp creates 0600; a patch is meant to be shared
            with os.fdopen(fd, "wb") as handle:
                handle.write(data)
                handle.flush()
                os.fsync(handle.fileno())
        for temp, path in temps:
            os.replace(temp, path)
    finally:
        for temp, _ in temps:
            temp.unlink(missing_ok=True)
    _fsync_directory(files[0][0].parent)


def _fsync_directory(directory: Path) -> None:
    # Makes the renames durable on POSIX; directories cannot be opened this way on Windows.
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
