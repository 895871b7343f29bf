"""Point-cloud I/O: round trips, the organized layout, and clear errors on bad files."""

from __future__ import annotations

import numpy as np
import pytest

from gal_ppl.errors import DataError
from gal_ppl.perception.cloud_io import Cloud, read_cloud, write_pcd


def _cloud(h=6, w=8, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, (h, w, 3))
    pts[..., 2] += 2.0
    pts[0, :3] = np.nan          # no depth
    cols = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    return Cloud(points=pts, colors=cols)


@pytest.mark.parametrize("binary", [True, False])
def test_organized_pcd_round_trip(tmp_path, binary):
    c = _cloud()
    write_pcd(tmp_path / "c.pcd", c, binary=binary)
    d = read_cloud(tmp_path / "c.pcd")
    assert d.organized and d.shape == (6, 8)
    assert np.array_equal(np.isnan(d.points), np.isnan(c.points))
    ok = c.valid()
    assert np.allclose(d.points[ok], c.points[ok], atol=1e-5)
    assert np.array_equal(d.colors, c.colors)
    assert d.valid().sum() == ok.sum() == 6 * 8 - 3


def test_unorganized_ply_and_shape(tmp_path):
    import open3d as o3d

    c = _cloud()
    flat = c.flat_points()[c.flat_points()[:, 0] == c.flat_points()[:, 0]]  # finite rows only
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(flat))
    pcd.colors = o3d.utility.Vector3dVector(np.full((len(flat), 3), 0.5))
    assert o3d.io.write_point_cloud(str(tmp_path / "c.ply"), pcd)
    d = read_cloud(tmp_path / "c.ply")
    assert not d.organized and d.shape == (len(flat),)
    assert np.allclose(d.points, flat, atol=1e-6)
    assert (d.colors == 128).all()
    with pytest.raises(DataError, match="cannot lay"):
        read_cloud(tmp_path / "c.ply", shape=(7, 7))


def test_truncated_pcd(tmp_path):
    write_pcd(tmp_path / "c.pcd", _cloud())
    blob = (tmp_path / "c.pcd").read_bytes()
    (tmp_path / "t.pcd").write_bytes(blob[: len(blob) - 50])
    with pytest.raises(DataError, match="truncated") as e:
        read_cloud(tmp_path / "t.pcd")
    assert "t.pcd" in str(e.value)
    (tmp_path / "h.pcd").write_bytes(blob[:60])  # cut inside the header
    with pytest.raises(DataError, match="header"):
        read_cloud(tmp_path / "h.pcd")


def test_truncated_real_compressed_pcd(tmp_path, real_data):
    blob = (real_data / "milk_cartoon_all_small_clorox.pcd").read_bytes()
    (tmp_path / "t.pcd").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(DataError, match="truncated"):
        read_cloud(tmp_path / "t.pcd")


def test_wrong_fields_and_counts(tmp_path):
    write_pcd(tmp_path / "c.pcd", _cloud(), binary=False)
    text = (tmp_path / "c.pcd").read_text()
    (tmp_path / "f.pcd").write_text(text.replace("FIELDS x y z rgb", "FIELDS x y w rgb"))
    with pytest.raises(DataError, match="no field") as e:
        read_cloud(tmp_path / "f.pcd")
    assert e.value.field == "FIELDS" and e.value.line == 3
    (tmp_path / "n.pcd").write_text(text.replace("POINTS 48", "POINTS 47"))
    with pytest.raises(DataError, match="WIDTH x HEIGHT"):
        read_cloud(tmp_path / "n.pcd")
    (tmp_path / "bad.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                                      "property float y\nend_header\n1 2\n")
    with pytest.raises(DataError, match="z"):
        read_cloud(tmp_path / "bad.ply")


def test_all_nan_missing_and_unknown(tmp_path):
    c = _cloud()
    c.points[:] = np.nan
    write_pcd(tmp_path / "nan.pcd", c)
    with pytest.raises(DataError, match="all NaN"):
        read_cloud(tmp_path / "nan.pcd")
    with pytest.raises(DataError, match="not found"):
        read_cloud(tmp_path / "missing.pcd")
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    with pytest.raises(DataError, match="format"):
        read_cloud(tmp_path / "x.xyz")


def test_real_frames_keep_layout_and_nans(real_data):
    milk = read_cloud(real_data / "milk_cartoon_all_small_clorox.pcd")
    mug = read_cloud(real_data / "table_scene_mug_stereo_textured.pcd")
    for c, share in ((milk, 0.21), (mug, 0.32)):  # NaN shares from ../shared/data/real/README.md
        assert c.organized and c.shape == (480, 640) and c.colors.shape == (480, 640, 3)
        assert abs((~c.valid()).mean() - share) < 0.01
