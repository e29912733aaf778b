"""Point-to-mesh distances and mesh files."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scatterscan.geometry.mesh import MeshError, point_mesh_distance, read_mesh, write_mesh_ply

TRI = np.array([[[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [0.0, 3.0, 0.0]]])


@pytest.mark.parametrize("p, d", [
    ((1.0, 1.0, 2.0), 2.0),        # above the interior: the plane distance
    ((1.0, 1.0, 0.0), 0.0),        # on the triangle
    ((-3.0, -4.0, 0.0), 5.0),      # nearest the vertex a
    ((6.0, 0.0, 0.0), 2.0),        # beyond the vertex b along ab
    ((2.0, -1.0, 0.0), 1.0),       # nearest the edge ab
    ((2.06, 1.58, 1.0), np.sqrt(1.0 + 0.1 ** 2)),  # beyond the hypotenuse 3x+4y=12 by 0.1
])
def test_distance_to_one_triangle(p, d):
    assert point_mesh_distance([p], TRI)[0] == pytest.approx(d, abs=1e-12)


coord = st.floats(-10, 10, allow_nan=False)


@given(st.tuples(coord, coord, coord), st.floats(0, 1), st.floats(0, 1))
@settings(max_examples=200, deadline=None)
def test_distance_is_at_most_that_to_any_point_of_the_triangle(p, a, b):
    if a + b > 1:
        a, b = 1 - a, 1 - b
    q = TRI[0, 0] + a * (TRI[0, 1] - TRI[0, 0]) + b * (TRI[0, 2] - TRI[0, 0])
    d = point_mesh_distance([p], TRI)[0]
    assert d <= np.linalg.norm(np.subtract(p, q)) + 1e-9
    assert d >= abs(p[2]) - 1e-9  # never nearer than the triangle's plane


def test_nearest_of_several_triangles():
    tris = np.concatenate([TRI, TRI + [0.0, 0.0, 5.0]])
    assert point_mesh_distance([(1.0, 1.0, 4.0), (1.0, 1.0, -1.0)], tris) == pytest.approx([1.0, 1.0])
    assert point_mesh_distance(np.zeros((0, 3)), tris).shape == (0,)
    with pytest.raises(ValueError, match="no triangles"):
        point_mesh_distance([(0, 0, 0)], np.zeros((0, 3, 3)))


def test_ply_round_trip(tmp_path):
    tris = np.concatenate([TRI, TRI[:, [0, 2, 1]] + [0.0, 0.0, 1.0]])
    p = write_mesh_ply(tmp_path / "m.ply", tris)
    assert np.allclose(read_mesh(p), tris)


def test_bad_mesh_files(tmp_path):
    with pytest.raises(MeshError, match="mesh file not found"):
        read_mesh(tmp_path / "nope.ply")
    (tmp_path / "m.stl").write_text("solid")
    with pytest.raises(MeshError, match=r"m.stl: meshes must be .ply or .obj"):
        read_mesh(tmp_path / "m.stl")
    (tmp_path / "m.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 7\n")
    with pytest.raises(MeshError, match="refers to vertex"):
        read_mesh(tmp_path / "m.obj")
    (tmp_path / "e.obj").write_text("v 0 0 0\n")
    with pytest.raises(MeshError, match="no faces"):
        read_mesh(tmp_path / "e.obj")
    (tmp_path / "b.ply").write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(MeshError, match="b.ply: cannot read"):
        read_mesh(tmp_path / "b.ply")
