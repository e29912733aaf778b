"""Mitsuba sensors that see the world as our cameras do (:mod:`scatterscan.geometry.camera`)."""

from __future__ import annotations

import numpy as np

from ...geometry.camera import Camera

__all__ = ["orthographic_to_world", "pinhole_sensor"]


def orthographic_to_world(camera: Camera) -> np.ndarray:
    """4x4 ``to_world`` of Mitsuba's ``orthographic`` sensor matching ``camera``.

    Mitsuba's orthographic sensor maps local ``x`` in ``[-1, 1]`` to the film width
    (film x along ``-x``) and local ``y`` in ``[-H/W, H/W]`` to its height (film y
    along ``-y``), looking along local ``+z``; its film pixel ``(i, j)`` covers
    ``[i, i+1) x [j, j+1)``, i.e. our pixel centre ``(u, v) = (i, j)``.

    Raises
    ------
    ValueError
        ``camera`` is not orthographic with square pixels and no skew.
    """
    K = camera.K
    if camera.model != "orthographic" or K[0, 1] != 0 or K[0, 0] != K[1, 1]:
        raise ValueError(f"camera {camera.name}: only orthographic cameras with square pixels "
                         "and no skew have a Mitsuba orthographic sensor")
    f = K[0, 0]
    r, dn, fw = camera.R
    # the world point (on Xc.z = 0) seen by the film centre, pixel ((W-1)/2, (H-1)/2)
    xc = np.array([((camera.width - 1) / 2 - K[0, 2]) / f, ((camera.height - 1) / 2 - K[1, 2]) / f,
                   0.0])
    origin = camera.R.T @ (xc - camera.t)
    s = camera.width / (2 * f)
    m = np.eye(4)
    m[:3, 0] = -r * s
    m[:3, 1] = -dn * s
    m[:3, 2] = fw
    m[:3, 3] = origin
    return m


def pinhole_sensor(camera: Camera) -> dict:
    """Mitsuba ``perspective`` sensor parameters matching a distortion-free pinhole ``camera``.

    The sensor looks along its local ``+z`` with film x along local ``-x`` and film y
    along local ``-y`` (as the orthographic one); ``fov`` is the full horizontal angle
    between the film's outer edges, ``W / 2 = fx tan(fov / 2)``, and the principal point's
    offset from the film centre is given in film widths and heights. ``to_world`` is
    returned as a 4 x 4 array (wrap it in ``mi.ScalarTransform4f``).

    Raises
    ------
    ValueError
        ``camera`` is not a pinhole with square pixels, no skew and no distortion.
    """
    K = camera.K
    if camera.model != "pinhole" or K[0, 1] != 0 or K[0, 0] != K[1, 1] or np.any(camera.dist):
        raise ValueError(f"camera {camera.name}: only distortion-free pinholes with square pixels and "
                         "no skew have a Mitsuba perspective sensor")
    f = float(K[0, 0])
    r, dn, fw = camera.R
    m = np.eye(4)
    m[:3, 0] = -r
    m[:3, 1] = -dn
    m[:3, 2] = fw
    m[:3, 3] = camera.center
    return {
        "type": "perspective",
        "fov_axis": "x",
        "fov": float(np.degrees(2.0 * np.arctan(camera.width / (2.0 * f)))),
        "principal_point_offset_x": float((K[0, 2] - (camera.width - 1) / 2.0) / camera.width),
        "principal_point_offset_y": float((K[1, 2] - (camera.height - 1) / 2.0) / camera.height),
        "near_clip": 1.0,
        "far_clip": 1e5,
        "to_world": m,
    }
