"""The entities of the view and how each is logged to Rerun.

One :class:`Scene` writes to one Rerun recording stream. Entity paths (world frame, z up,
metres):

- ``scene/crane/<link>``: each link's pose (a transform per tick); its collision boxes,
  logged once, under ``scene/crane/<link>/shape``; ``scene/crane/hanger`` the line from
  the crane tip down to the grapple head.
- ``scene/logs``: the logs' boxes per tick (held logs tinted); ``scene/ground/terrain`` and
  ``scene/ground/apron`` the ground of the episode; ``scene/target`` the target grasp
  position and log axis; ``scene/grasp_point`` the grapple's grasp point per tick.
- ``scene/paths/tip``, ``scene/paths/grapple``: where the tip and the grapple went this
  episode.
- ``scene/zones/<name>`` the keep-out volumes, ``scene/zones/<name>/margin`` the same grown
  by the fence margin, ``scene/zones/reach`` the reach limit.
- ``camera/depth``, ``camera/grey``: the virtual camera's 64 x 64 images.
- ``plots/cmd/v_tip`` (vx, vy, vz [m/s]), ``plots/cmd/rotate``, ``plots/input/<source>``;
  ``plots/grip/command`` and ``plots/grip/opening`` (0 closed .. 1 open);
  ``plots/status/source`` (0 none, 1 operator, 2 agent, 3 blend, -1 stale),
  ``plots/status/limited``, ``plots/status/estop`` (0 / 1);
  ``plots/reward/r_target``, ``r_guide``, ``r_energy``.
- ``events``: a text log (episodes, who drives, e-stop).

The timeline ``tick`` counts control ticks; every tick has one scene frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from craneassist.errors import require
from craneassist.view import geometry as geo

rr = require("rerun", "view")
rrb = require("rerun.blueprint", "view")

#: Code of each command source on ``plots/status/source``.
SOURCE_CODES = {"stale": -1, "none": 0, "operator": 1, "agent": 2, "blend": 3}
REWARD_TERMS = ("r_target", "r_guide", "r_energy")

CRANE_COLOURS = {  # the URDF's materials: dark vehicle, steel booms, yellow grapple
    "forwarder": (51, 51, 51),
    "grapple_head": (242, 204, 26),
    "jaw_left_link": (242, 204, 26),
    "jaw_right_link": (242, 204, 26),
}
STEEL = (217, 115, 26)
HELD = (90, 170, 255)
ZONE = (230, 40, 40, 70)
MARGIN = (255, 140, 0)


def blueprint_eye() -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The 3D view's default camera: (eye, look target) [m], the crane seen from its side."""
    return (-2.0, -16.0, 11.0), (2.0, 0.0, 1.0)


def blueprint(eye=None, look_target=None, time_selection: tuple[int, int] | None = None):
    """The layout: the 3D scene left; camera images, commands, status, rewards right.

    Args:
        eye, look_target: where the 3D view's camera starts and what it looks at [m]
            (default: :func:`blueprint_eye`).
        time_selection: (first, last) ticks that playback loops over; None: no loop.
    """
    d_eye, d_look = blueprint_eye()
    eye = d_eye if eye is None else eye
    look_target = d_look if look_target is None else look_target
    scene = rrb.Spatial3DView(
        origin="scene",
        name="crane",
        eye_controls=rrb.EyeControls3D(
            position=eye, look_target=look_target, eye_up=(0.0, 0.0, 1.0)
        ),
    )
    side = rrb.Vertical(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="camera/depth", name="camera depth"),
            rrb.Spatial2DView(origin="camera/grey", name="camera grey"),
        ),
        rrb.TimeSeriesView(
            origin="plots", contents=["plots/cmd/**", "plots/input/**"], name="tip command"
        ),
        rrb.TimeSeriesView(origin="plots/grip", name="grip"),
        rrb.TimeSeriesView(origin="plots/status", name="source, fence limited, e-stop"),
        rrb.TimeSeriesView(origin="plots/reward", name="reward terms"),
        row_shares=[2.0, 1.0, 1.0, 1.0, 1.0],
    )
    loop = {}
    if time_selection is not None:
        first, last = (int(t) for t in time_selection)
        loop = {
            "loop_mode": "selection",
            "time_selection": rrb.components.AbsoluteTimeRange(first, last),
        }
    return rrb.Blueprint(
        rrb.Horizontal(scene, side, column_shares=[3.0, 2.0]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="tick", **loop),
    )


def load_fence(zones):
    """``zones`` as a ``GeoFence``: a zone file path, a fence, or None."""
    if zones is None:
        return None
    from craneassist.bridge.geofence import GeoFence

    if isinstance(zones, GeoFence):
        return zones
    return GeoFence.from_file(Path(zones))


def _rgb(grey: float) -> tuple[int, int, int]:
    g = int(round(255 * min(max(float(grey), 0.0), 1.0)))
    return (g, g, g)


class Scene:
    """Logs the crane, the pile, the zones and the signals to a Rerun recording stream.

    Args:
        rec: the ``rerun.RecordingStream``.
        crane: the crane's collision boxes by link (default: the bundled crane's).
        path_points: longest tip and grapple path kept [points].
    """

    def __init__(self, rec, crane: dict[str, geo.LinkBoxes] | None = None, path_points: int = 4000):
        self.rec = rec
        self.crane = crane if crane is not None else geo.crane_boxes()
        self.tip_path = geo.Path3D(path_points)
        self.grapple_path = geo.Path3D(path_points)
        self._log_colours: list[tuple[int, int, int]] = []
        self._log_static()

    # -- time -------------------------------------------------------------------------
    def set_tick(self, tick: int, stamp: float | None = None) -> None:
        """Put what follows on control tick ``tick`` (and wall-clock ``stamp`` [s, Unix])."""
        self.rec.set_time("tick", sequence=int(tick))
        if stamp is not None:
            self.rec.set_time("stamp", timestamp=float(stamp))

    # -- once ---------------------------------------------------------------------------
    def _log_static(self) -> None:
        log = self.rec.log
        log("scene", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for link, boxes in self.crane.items():
            colour = CRANE_COLOURS.get(link, STEEL)
            log(
                f"scene/crane/{link}/shape",
                rr.Boxes3D(
                    centers=boxes.centers,
                    half_sizes=boxes.half_sizes,
                    quaternions=[rr.Quaternion(xyzw=q) for q in boxes.quaternions],
                    colors=[colour] * len(boxes.centers),
                    fill_mode="Solid",
                ),
                static=True,
            )
        log("plots/cmd/v_tip", rr.SeriesLines(names=["vx", "vy", "vz"]), static=True)
        log("plots/cmd/rotate", rr.SeriesLines(names=["rotate"]), static=True)
        log("plots/grip/command", rr.SeriesLines(names=["grip command"]), static=True)
        log("plots/grip/opening", rr.SeriesLines(names=["jaw opening"]), static=True)
        for name in ("source", "limited", "estop"):
            log(f"plots/status/{name}", rr.SeriesLines(names=[name]), static=True)
        for name in REWARD_TERMS:
            log(f"plots/reward/{name}", rr.SeriesLines(names=[name]), static=True)

    def log_zones(self, fence) -> None:
        """The keep-out volumes, their margin and the reach of a ``GeoFence`` (static)."""
        from craneassist.bridge.geofence import Box, Cylinder

        log = self.rec.log
        m = float(fence.config.margin)
        for k in fence.keepouts:
            path = f"scene/zones/{rr.escape_entity_path_part(k.name)}"
            if isinstance(k, Box):
                size = k.max - k.min
                log(
                    path,
                    rr.Boxes3D(
                        mins=[k.min],
                        sizes=[size],
                        colors=[ZONE],
                        labels=[k.name],
                        fill_mode="TransparentFillMajorWireframe",
                    ),
                    static=True,
                )
                log(
                    f"{path}/margin",
                    rr.Boxes3D(
                        mins=[k.min - m],
                        sizes=[size + 2 * m],
                        colors=[MARGIN],
                        fill_mode="MajorWireframe",
                    ),
                    static=True,
                )
            elif isinstance(k, Cylinder):
                centre = [float(k.center[0]), float(k.center[1]), float(k.z.mean())]
                length = float(k.z[1] - k.z[0])
                log(
                    path,
                    rr.Cylinders3D(
                        centers=[centre],
                        lengths=[length],
                        radii=[k.radius],
                        colors=[ZONE],
                        labels=[k.name],
                        fill_mode="TransparentFillMajorWireframe",
                    ),
                    static=True,
                )
                log(
                    f"{path}/margin",
                    rr.Cylinders3D(
                        centers=[centre],
                        lengths=[length + 2 * m],
                        radii=[k.radius + m],
                        colors=[MARGIN],
                        fill_mode="MajorWireframe",
                    ),
                    static=True,
                )
        if fence.max_reach is not None:
            ring = geo.circle(fence.axis, fence.max_reach, 0.05)
            log(
                "scene/zones/reach",
                rr.LineStrips3D(
                    [ring], colors=[MARGIN], radii=[0.03], labels=[f"reach {fence.max_reach:g} m"]
                ),
                static=True,
            )

    # -- per episode ----------------------------------------------------------------------
    def log_ground(self, terrain, origin, yaw: float, apron_half: float | None, colour) -> None:
        """The heightfield patch ``terrain`` (``sim.terrain.Terrain``) and its apron, placed
        at ``origin`` turned ``yaw`` [m, rad], in ``colour`` (RGB in [0, 1])."""
        rgb = tuple(int(round(255 * c)) for c in colour)
        verts, tris, normals = geo.terrain_mesh(terrain.heights, terrain.size, origin, yaw)
        shade = (0.75 + 0.25 * normals[:, 2:3]) * np.array(rgb)
        self.rec.log(
            "scene/ground/terrain",
            rr.Mesh3D(
                vertex_positions=verts,
                triangle_indices=tris,
                vertex_normals=normals,
                vertex_colors=shade.astype(np.uint8),
            ),
        )
        if apron_half is not None:
            av, at = geo.apron_mesh(terrain.size, apron_half, origin, yaw)
            self.rec.log(
                "scene/ground/apron",
                rr.Mesh3D(
                    vertex_positions=av,
                    triangle_indices=at,
                    vertex_normals=np.tile([0.0, 0.0, 1.0], (len(av), 1)),
                    albedo_factor=(*[int(0.85 * c) for c in rgb], 255),
                ),
            )

    def set_log_colours(self, greys) -> None:
        """The grey level [0, 1] of each log of the episode."""
        self._log_colours = [_rgb(g) for g in greys]

    def log_target(self, target) -> None:
        """The target grasp pose (x, y, z [m], yaw [rad]): a point and the target log's axis."""
        t = np.asarray(target, dtype=float)
        d = 1.0 * np.array([np.cos(t[3]), np.sin(t[3]), 0.0])
        self.rec.log(
            "scene/target",
            rr.Points3D([t[:3]], radii=[0.09], colors=[(230, 30, 200)], labels=["target"]),
        )
        self.rec.log(
            "scene/target/axis",
            rr.LineStrips3D([[t[:3] - d, t[:3] + d]], radii=[0.025], colors=[(230, 30, 200)]),
        )

    def clear_paths(self) -> None:
        self.tip_path.clear()
        self.grapple_path.clear()

    def event(self, text: str, level: str = "INFO") -> None:
        self.rec.log("events", rr.TextLog(text, level=level))

    # -- per tick -------------------------------------------------------------------------
    def log_crane(self, poses: dict[str, geo.Pose]) -> None:
        """Every link's pose (link -> (position, quaternion xyzw)) and the hanger line."""
        log = self.rec.log
        for link, (pos, quat) in poses.items():
            if link in self.crane:
                log(
                    f"scene/crane/{link}",
                    rr.Transform3D(translation=pos, quaternion=rr.Quaternion(xyzw=quat)),
                )
        tip, head = poses.get("crane_tip"), poses.get("grapple_head")
        if tip is not None and head is not None:
            log(
                "scene/crane/hanger",
                rr.LineStrips3D([[tip[0], head[0]]], radii=[0.05], colors=[(40, 40, 40)]),
            )

    def log_logs(self, poses, length: float, thickness: float, held=()) -> None:
        """The logs at ``poses`` ((n, 7) [m], xyzw), those at indices ``held`` tinted."""
        centers, half, quats = geo.log_boxes(poses, length, thickness)
        n = len(centers) // 2
        colours = list(self._log_colours[:n]) + [(140, 110, 80)] * max(
            0, n - len(self._log_colours)
        )
        for i in held:
            if 0 <= i < n:
                colours[i] = HELD
        self.rec.log(
            "scene/logs",
            rr.Boxes3D(
                centers=centers,
                half_sizes=half,
                quaternions=[rr.Quaternion(xyzw=q) for q in quats],
                colors=[c for c in colours for _ in range(2)],
                fill_mode="Solid",
            ),
        )

    def log_paths(self, tip, grapple=None) -> None:
        """Extend the tip (and grapple) paths by this tick's positions [m]."""
        self.rec.log(
            "scene/paths/tip",
            rr.LineStrips3D([self.tip_path.add(tip)], radii=[0.03], colors=[(30, 110, 230)]),
        )
        if grapple is not None:
            self.rec.log(
                "scene/paths/grapple",
                rr.LineStrips3D(
                    [self.grapple_path.add(grapple)], radii=[0.03], colors=[(240, 170, 20)]
                ),
            )

    def log_grasp_point(self, point) -> None:
        self.rec.log(
            "scene/grasp_point",
            rr.Points3D([np.asarray(point, dtype=float)], radii=[0.06], colors=[(240, 170, 20)]),
        )

    def log_camera(self, image) -> None:
        """The virtual camera's image (2, 64, 64): depth and grey, each in [0, 1]."""
        img = np.asarray(image, dtype=np.float32)
        self.rec.log(
            "camera/depth",
            rr.DepthImage(img[0], meter=1.0, colormap="viridis"),
        )
        grey = (np.clip(img[1], 0.0, 1.0) * 255).astype(np.uint8)
        self.rec.log("camera/grey", rr.Image(grey, color_model="L"))

    def log_command(self, cmd) -> None:
        """The tip command applied this tick (a ``TipCommand``)."""
        log = self.rec.log
        log("plots/cmd/v_tip", rr.Scalars(np.asarray(cmd.v_tip, dtype=float)))
        log("plots/cmd/rotate", rr.Scalars(float(cmd.rotate)))
        log("plots/grip/command", rr.Scalars(float(cmd.grip)))

    def log_status(
        self, source: str | None = None, limited: bool | None = None, estop: bool | None = None
    ) -> None:
        """Who gave this tick's command, whether the fence changed it, the e-stop (those given)."""
        log = self.rec.log
        if source is not None:
            log("plots/status/source", rr.Scalars(float(SOURCE_CODES.get(source, 0))))
        if limited is not None:
            log("plots/status/limited", rr.Scalars(float(bool(limited))))
        if estop is not None:
            log("plots/status/estop", rr.Scalars(float(bool(estop))))

    def log_input(self, name: str, cmd) -> None:
        """A source's own tip command (``plots/input/<name>``), before arbitration."""
        self.rec.log(f"plots/input/{name}", rr.Scalars(np.asarray(cmd.v_tip, dtype=float)))

    def log_opening(self, opening: float) -> None:
        self.rec.log("plots/grip/opening", rr.Scalars(float(opening)))

    def log_rewards(self, info: dict) -> None:
        """The reward terms of this tick (``info["r_target"]``, ``["r_guide"]``, ``["r_energy"]``)."""
        for name in REWARD_TERMS:
            if name in info:
                self.rec.log(f"plots/reward/{name}", rr.Scalars(float(info[name])))
