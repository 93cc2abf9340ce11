"""The director's scene, drawn for both modes: every node the page shows (rails and their gizmos, obstacles, actors,
drones with their frusta and camera pictures, planned horizons, the draft's points), kept so that a mode switch or a
redraw removes them, and the colours of drones and actors."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from protocol.shot import Obstacle
from studio.director.page import Page
from studio.director.picture import Panel
from studio.recording.foxglove_scene import ACTOR_COLORS, DRONE_COLORS, OBSTACLE_COLOR
from vehicle.rail import Rail

__all__ = ["Drawing", "actor_color", "drone_color"]

Color = tuple[int, int, int]


def _rgb(c: Sequence[int]) -> Color:
    return (int(c[0]), int(c[1]), int(c[2]))


def drone_color(names: Sequence[str], drone: str) -> Color:
    """The colour of `drone` among `names` (the drones of the mode shown), by its place."""
    k = names.index(drone) if drone in names else len(names)
    return _rgb(DRONE_COLORS[k % len(DRONE_COLORS)])


def actor_color(k: int) -> Color:
    """The colour of the k-th actor."""
    return _rgb(ACTOR_COLORS[k % len(ACTOR_COLORS)])


def _xyz(p: Sequence[float] | np.ndarray) -> tuple[float, ...]:
    return tuple(float(c) for c in p)


def _segments(points: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
    """(N-1, 2, 3) segments joining consecutive points."""
    pts = np.asarray(points, dtype=np.float32)
    return np.stack([pts[:-1], pts[1:]], axis=1)


class Drawing:
    """The nodes on the page's scene: `nodes` by key (those updated in place: ``rail/<drone>/...``, ``drone/<drone>``,
    ``frustum/``, ``label/``, ``picture/``, ``horizon/``, ``actor/``), and the rest, all removed by :meth:`clear`."""

    def __init__(self, page: Page) -> None:
        self.page = page
        self.nodes: dict[str, Any] = {}
        self._rest: list[Any] = []

    @property
    def scene(self) -> Any:
        return self.page.scene   # the server's (every page's) or one browser page's own

    def _keep(self, node: Any, key: str | None = None) -> Any:
        if key is None:
            self._rest.append(node)
        else:
            self.nodes[key] = node
        return node

    def clear(self) -> None:
        # the deepest first: viser removes a node's children with it, and warns of each one removed again
        nodes = sorted([*self.nodes.values(), *self._rest], key=lambda n: -str(getattr(n, "name", "")).count("/"))
        for node in nodes:
            try:
                node.remove()
            except Exception:  # noqa: BLE001 - already gone
                pass
        self.nodes.clear()
        self._rest.clear()

    # ------------------------------------------------------------------ both modes
    def rail(self, name: str, points: Sequence[Sequence[float]], closed: bool, color: Color, *, gizmos_visible: bool,
             on_gizmo: Callable[[int, Any], None]) -> None:
        """Drone `name`'s rail, smooth as flown, with a gizmo on each point (``on_gizmo(k, event)``), drawn again."""
        for k in [k for k in self.nodes if k.startswith(f"rail/{name}/")]:
            self.nodes.pop(k).remove()
        try:
            smooth = np.asarray(Rail(points, closed=closed).sample(100), dtype=np.float32)
        except (ValueError, TypeError):   # not a rail (yet): its points as they are
            smooth = np.asarray(points, dtype=np.float32)
        if len(smooth) >= 2:
            self._keep(self.scene.add_line_segments(f"/rails/{name}/line", _segments(smooth), color, thickness=0.03),
                       f"rail/{name}/line")
        for k, p in enumerate(points):
            g = self.scene.add_transform_controls(f"/rails/{name}/p{k}", scale=0.6, disable_rotations=True,
                                                  position=_xyz(p), visible=gizmos_visible)
            g.on_update(lambda e, k=k: on_gizmo(k, e))
            self._keep(g, f"rail/{name}/p{k}")

    def obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        for k, o in enumerate(obstacles):
            self._keep(self.scene.add_icosphere(f"/obstacles/{k}", radius=1.0, color=OBSTACLE_COLOR, scale=_xyz(o.radii),
                                                opacity=0.5, position=_xyz(o.center)))

    def show_gizmos(self, follow: dict[int, str]) -> None:
        """While a page looks through a camera its clicks frame: the rail gizmos are hidden (they would grab the
        clicks), and so are the body and frustum of the drone looked through (the viewer sits inside them)."""
        visible = not follow
        inside = set(follow.values())
        for key, node in list(self.nodes.items()):
            if key.startswith("rail/") and not key.endswith("/line"):
                node.visible = visible
            elif key.startswith(("drone/", "frustum/")):
                node.visible = key.split("/", 1)[1] not in inside

    def picture(self, path: str, image: np.ndarray, panel: Panel, on_click: Callable[[Any], None],
                key: str | None = None) -> Any:
        """A camera's picture hung as `panel`; a click on it: ``on_click(event)``."""
        img = self.scene.add_image(path, image, render_width=panel.width_m, render_height=panel.height_m,
                                   position=panel.position, wxyz=panel.wxyz, format="jpeg")
        img.on_click(on_click)
        return self._keep(img, key)

    # ------------------------------------------------------------------ the live scene
    def actor(self, name: str, position: Sequence[float], color: Color, radii: Sequence[float]) -> None:
        node = self.nodes.get(f"actor/{name}")
        if node is not None:
            node.position = _xyz(position)
            return
        self._keep(self.scene.add_icosphere(f"/actors/{name}", radius=1.0, color=color, scale=tuple(radii), opacity=0.8,
                                            position=tuple(position)), f"actor/{name}")
        self._keep(self.scene.add_label(f"/actors/{name}/label", name, position=(0.0, 0.0, 1.3)), f"actor/{name}/label")

    def horizon(self, name: str, positions: np.ndarray, color: Color) -> None:
        """The drone's planned positions as a line, moved in place while their count stays."""
        seg = _segments(positions)
        line = self.nodes.get(f"horizon/{name}")
        if line is not None and line.points.shape == seg.shape:
            line.points = seg
        else:
            self._keep(self.scene.add_line_segments(f"/drones/{name}/horizon", seg, color, thickness=0.04), f"horizon/{name}")

    def drone(self, name: str, x: np.ndarray, panel: Panel, color: Color, intrinsics: Sequence[float], *, inside: bool,
              on_click: Callable[[Any], None]) -> None:
        """Drone `name` in state x: its body, label, camera frustum and picture (hung as `panel`), made or moved; the
        body and frustum hidden when a page looks through its camera (`inside`)."""
        p = _xyz(x[:3])
        body = self.nodes.get(f"drone/{name}")
        if body is None:
            w, h, _fx, fy = intrinsics[:4]
            self._keep(self.scene.add_icosphere(f"/drones/{name}/body", radius=0.25, color=color, position=p,
                                                visible=not inside), f"drone/{name}")
            self._keep(self.scene.add_label(f"/drones/{name}/label", name, position=p), f"label/{name}")
            self._keep(self.scene.add_camera_frustum(f"/drones/{name}/frustum", fov=2 * math.atan(h / (2 * fy)), aspect=w / h,
                                                     scale=0.5, color=color, position=p, wxyz=panel.wxyz, visible=not inside),
                       f"frustum/{name}")
            self.picture(f"/drones/{name}/picture", np.full((24, 42, 3), 90, np.uint8), panel, on_click, f"picture/{name}")
            return
        body.position = p
        self.nodes[f"label/{name}"].position = (p[0], p[1], p[2] + 0.45)
        self.nodes[f"frustum/{name}"].position = p
        self.nodes[f"frustum/{name}"].wxyz = panel.wxyz
        pic = self.nodes[f"picture/{name}"]
        pic.position, pic.wxyz = panel.position, panel.wxyz

    def drone_label(self, name: str, text: str) -> None:
        self.nodes[f"label/{name}"].text = text

    def drone_picture(self, name: str, image: np.ndarray) -> None:
        self.nodes[f"picture/{name}"].image = image

    # ------------------------------------------------------------------ the draft's points
    def gizmo(self, path: str, position: Sequence[float], on_release: Callable[[list[float]], None]) -> None:
        """A gizmo on a point of the draft: where it is let go, ``on_release(new position)``."""
        g = self.scene.add_transform_controls(path, scale=0.5, disable_rotations=True, position=_xyz(position))

        def on_update(e: Any) -> None:
            if e.phase == "end":
                on_release([float(c) for c in e.target.position])
        g.on_update(on_update)
        self._keep(g)

    def marker(self, path: str, local: Sequence[float], panel: Panel, on_release: Callable[[list[float]], None]) -> None:
        """A framing goal's marker on a camera's picture (`path` under the picture's, `local` in its frame): dragged
        in the picture's plane only, within it; where it is let go, ``on_release(local position)``."""
        w, h = panel.width_m / 2, panel.height_m / 2
        g = self.scene.add_transform_controls(path, scale=0.25, disable_rotations=True, active_axes=(True, True, False),
                                              position=_xyz(local), translation_limits=((-w, w), (-h, h), (-1.0, 1.0)))

        def on_update(e: Any) -> None:
            if e.phase == "end":
                on_release([float(c) for c in e.target.position])
        g.on_update(on_update)
        self._keep(g)

    def body(self, path: str, color: Color, *, radius: float, scale: float | Sequence[float] = 1.0,
             opacity: float | None = None) -> None:
        scale = scale if isinstance(scale, float) else _xyz(scale)
        self._keep(self.scene.add_icosphere(path, radius=radius, color=color, scale=scale, opacity=opacity))

    def label(self, path: str, text: str, position: Sequence[float]) -> None:
        self._keep(self.scene.add_label(path, text, position=_xyz(position)))

    def path(self, path: str, points: Sequence[Sequence[float]], color: Color) -> None:
        """A polyline through `points` (nothing for fewer than two)."""
        if len(points) >= 2:
            self._keep(self.scene.add_line_segments(path, _segments(points), color, thickness=0.03))
