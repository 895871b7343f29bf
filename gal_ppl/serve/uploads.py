"""Uploaded scenes: a PCD/PLY point cloud or an RGB-D frame (colour PNG + 16-bit depth PNG).

The bytes are written (atomically) under the server's upload folder, in a fresh folder per
upload with names the server chooses; the client's file name is only echoed in messages.
Validation is the loaders' own: :func:`gal_ppl.perception.cloud_io.read_cloud` for clouds,
:func:`gal_ppl.data.rgbd.check_frame_sizes` and :func:`gal_ppl.data.rgbd.load_frame` for
frames; then the scene is segmented and featurised as the model's training data was
(:func:`gal_ppl.perception.recipe.featurise_like`). Any :class:`~gal_ppl.errors.DataError` comes back
as a :class:`~gal_ppl.serve.session.RequestError` naming the uploaded file.
"""

from __future__ import annotations

import itertools
import shutil
import uuid
from pathlib import Path
from typing import Any

from gal_ppl.data.files import atomic_write_bytes
from gal_ppl.data.model import Camera, Scene
from gal_ppl.data.rgbd import check_frame_sizes, load_frame, png_size
from gal_ppl.errors import GalError
from gal_ppl.perception.cloud_io import read_cloud
from gal_ppl.perception.recipe import RECIPE_KEY, featurise_like
from gal_ppl.serve.schemas import MAX_NUMBER
from gal_ppl.serve.session import RequestError

__all__ = ["save_upload"]

_counter = itertools.count(1)


def _float(fields: dict[str, str], key: str, default: float) -> float:
    v = fields.get(key, "")
    if v.strip() == "":
        return default
    try:
        x = float(v)
    except ValueError:
        raise RequestError(f"field {key!r} should be a number, got {v!r}") from None
    if not (x > 0 and x < MAX_NUMBER):
        raise RequestError(f"field {key!r} should be a positive number below 1e6, got {v!r}")
    return x


def _message(exc: Exception, folder: Path, names: dict[str, str]) -> str:
    msg = str(exc)
    for server_name, client_name in names.items():
        msg = msg.replace(str(folder / server_name), client_name)
    return msg.replace(str(folder), "upload")


def save_upload(session: Any, uploads: Path, parts: dict[str, tuple[str, bytes]],
                fields: dict[str, str]) -> Any:
    """A featurised :class:`~gal_ppl.data.model.Scene` from the upload's parts (see the module
    docstring); raises :class:`RequestError` with a message for the page."""

    if "cloud" in parts and ("color" in parts or "depth" in parts):
        raise RequestError("upload either a cloud, or a colour and a depth image, not both")
    if "cloud" not in parts and not ("color" in parts and "depth" in parts):
        raise RequestError("upload a .pcd/.ply cloud, or a colour PNG and a depth PNG")
    n = next(_counter)
    sid = f"upload-{n}"
    folder = Path(uploads) / f"{sid}-{uuid.uuid4().hex[:8]}"
    folder.mkdir(parents=True, exist_ok=False)
    names: dict[str, str] = {}
    try:
        if "cloud" in parts:
            client, data = parts["cloud"]
            ext = Path(client).suffix.lower()
            if ext not in (".pcd", ".ply"):
                raise RequestError(f"{client!r}: a cloud should be a .pcd or .ply file")
            name = f"cloud{ext}"
            atomic_write_bytes(folder / name, data)
            names[name] = client
            scene = Scene(id=sid, objects=[], cloud_path=folder / name, info={"uploaded": True})
        else:
            for key in ("color", "depth"):
                client, data = parts[key]
                if Path(client).suffix.lower() != ".png":
                    raise RequestError(f"{client!r}: the {key} image should be a .png file")
                atomic_write_bytes(folder / f"frame.{key}.png", data)
                names[f"frame.{key}.png"] = client

            w, h, _ = png_size(folder / "frame.color.png")
            cam = Camera(width=w, height=h, fx=_float(fields, "fx", 525.0), fy=_float(fields, "fy", 525.0),
                         cx=_float(fields, "cx", (w - 1) / 2), cy=_float(fields, "cy", (h - 1) / 2),
                         depth_scale=_float(fields, "depth_scale", 1000.0))
            scene = Scene(id=sid, objects=[], camera=cam, color_path=folder / "frame.color.png",
                          depth_path=folder / "frame.depth.png", info={"uploaded": True})
            check_frame_sizes(scene, folder)
        if scene.cloud_path is not None:
            read_cloud(scene.cloud_path)
        else:
            load_frame(scene)
        model = session.model
        scene = featurise_like(scene, model.extractor, model.config.get(RECIPE_KEY))
        if not scene.objects:
            raise RequestError("no objects found on a table in this upload")
        scene.info["uploaded"] = True
        return scene
    except RequestError:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    except GalError as exc:
        shutil.rmtree(folder, ignore_errors=True)
        raise RequestError(f"upload rejected: {_message(exc, folder, names)}") from None
    except (ValueError, OSError) as exc:  # a loader's lower layer (PIL, open3d) refusing the bytes
        shutil.rmtree(folder, ignore_errors=True)
        raise RequestError(f"upload rejected: {_message(exc, folder, names)}") from None
