"""Where a detection is on the water: from the box centre, the drone's position and the camera.

Assumptions, stated because they bound the error:

* The water is a flat plane at the altitude of home (take-off), so the height of the camera above
  it is the relative altitude. Fine over sea and lakes; wrong over hills, which we never review.
* Pinhole camera without distortion, horizontal field of view ``hfov_deg`` across the frame width,
  square pixels, principal point at the frame centre.
* The camera looks along the vehicle heading (or the gimbal heading when the log gives one:
  ``camera_heading``, a DJI .SRT's G.PRY), tilted down by ``-pitch_deg`` (-90 = straight down, the
  default, "nadir"; a position's own ``camera_pitch`` where the log gives the gimbal's); roll is
  zero, as a gimbal keeps it. Image up is forward.
* Small distances: a local east-north plane around the drone (equirectangular, WGS-84 mean radius).

A ray above the horizon never meets the water: no position (None).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6_371_008.8


@dataclass(frozen=True)
class Camera:
    hfov_deg: float = 82.0  # a typical drone camera (DJI wide lenses: 78-84 degrees)
    pitch_deg: float = -90.0  # nadir

    @classmethod
    def from_mission(cls, mission: dict) -> Camera:
        cam = mission.get("camera") or {}
        return cls(float(cam.get("hfov_deg", cls.hfov_deg)), float(cam.get("pitch_deg", cls.pitch_deg)))


def ground_offset(u: float, v: float, width: int, height_m: float, hfov_deg: float, pitch_deg: float):
    """(forward, right) metres on the water of the pixel ``u`` right and ``v`` down of the centre."""
    f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
    theta = math.radians(-pitch_deg)  # depression of the optical axis below the horizon
    down = v * math.cos(theta) + f * math.sin(theta)
    if down <= 1e-9 or height_m <= 0:
        return None
    t = height_m / down
    return t * (f * math.cos(theta) - v * math.sin(theta)), t * u


def ground_position(position: dict, box, width: int, height: int, camera: Camera = Camera()) -> tuple[float, float] | None:
    """(lat, lon) of the centre of ``box`` (pixel xyxy), or None when it cannot be placed."""
    if not position or position.get("lat") is None or position.get("lon") is None:
        return None
    h = position.get("alt_rel")
    if h is None:
        return None
    pitch = position.get("camera_pitch")
    pitch = camera.pitch_deg if pitch is None else pitch
    x1, y1, x2, y2 = (float(v) for v in box)
    off = ground_offset((x1 + x2) / 2 - width / 2, (y1 + y2) / 2 - height / 2, width, float(h), camera.hfov_deg,
                        float(pitch))
    if off is None:
        return None
    forward, right = off
    heading = position.get("camera_heading")
    psi = math.radians(float(position.get("heading") or 0.0) if heading is None else float(heading))
    north = forward * math.cos(psi) - right * math.sin(psi)
    east = forward * math.sin(psi) + right * math.cos(psi)
    lat0 = math.radians(float(position["lat"]))
    lat = float(position["lat"]) + math.degrees(north / EARTH_RADIUS_M)
    lon = float(position["lon"]) + math.degrees(east / (EARTH_RADIUS_M * math.cos(lat0)))
    return lat, lon
