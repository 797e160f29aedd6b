"""Animations of saved closed-loop episodes (``simulate --save-episodes``): a GIF or an MP4.

One matplotlib figure (Agg, no display) is drawn once with the map around the ego's path; each
frame only moves its artists (the agents, the ego and its plan, the lights, the texts) and the
view, and is read back from the canvas buffer, so a 15 s episode (151 frames) takes seconds.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib import patheffects
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Polygon
from PIL import Image

from int2planner.errors import InputError
from int2planner.geometry import box_corners
from int2planner.scenario.types import AgentState, AgentType, AreaKind, LaneKind, TrafficLightState
from int2planner.simulation.recording import SavedEpisode, load_episode, map_layers
from int2planner.store.dataset import atomic_write
from int2planner.viz.render import EGO_COLOR, LIGHT_COLORS, TYPE_COLORS

SUFFIXES = (".gif", ".mp4")
DPI = 100
BACKGROUND = "#f4f4f0"
AREA_FILL = {
    AreaKind.WALKING_AREA: "#d9d4c7",
    AreaKind.CROSSWALK: "#e8e0c8",
    AreaKind.DRIVABLE: "#cfcfcf",
    AreaKind.JUNCTION: "#c4c4c4",
}
LANE_FILL = {
    LaneKind.LANE: "#c4c4c4",
    LaneKind.CONNECTOR: "#c4c4c4",
    LaneKind.CROSSWALK: "#ebe7dc",
    LaneKind.SIDEWALK: "#d9d4c7",
    LaneKind.BIKE_LANE: "#cfe3cf",
}
PLAN_COLOR = "#ff6d00"
ROUTE_COLOR = "#1565c0"
EXPERT_COLOR = "#333333"
FAIL_COLOR = "#c2185b"
UNKNOWN_LIGHT = "#9e9e9e"
BOX = {"boxstyle": "round,pad=0.3", "fc": "white", "ec": "#888888", "alpha": 0.85}
FAIL_BOX = {"boxstyle": "round,pad=0.35", "fc": FAIL_COLOR, "ec": "none"}
#: short labels of the failed metrics at their markers
SHORT = {
    "no_ego_at_fault_collisions": "collision",
    "drivable_area_compliance": "off road",
    "driving_direction_compliance": "wrong way",
    "ego_is_making_progress": "no progress",
    "time_to_collision_within_bound": "TTC",
    "speed_limit_compliance": "speeding",
    "ego_is_comfortable": "discomfort",
}


def _check_args(out: Path, fps: int, stride: int) -> str:
    suffix = out.suffix.lower()
    if suffix not in SUFFIXES:
        raise InputError(f"--out {out}: expected a .gif or .mp4 file")
    if fps < 1:
        raise InputError(f"--fps {fps}: must be at least 1")
    if stride < 1:
        raise InputError(f"--stride {stride}: must be at least 1")
    return suffix


def _ragged(offsets: np.ndarray, values: np.ndarray) -> list[np.ndarray]:
    return [values[offsets[i] : offsets[i + 1]] for i in range(len(offsets) - 1)]


def _map_from_dataset(ep: SavedEpisode, dataset: Path, radius_m: float) -> dict[str, np.ndarray]:
    """:func:`map_layers` of the episode's map read from ``dataset``, around the ego's path."""
    from int2planner.store import Dataset

    map_id = str(ep.meta.get("map_id"))
    try:
        m = Dataset(dataset).map(map_id)
    except (KeyError, FileNotFoundError, ValueError) as e:
        raise InputError(f"--data {dataset}: no map {map_id} of the episode ({e})") from None
    xy = ep.ego[:, :2]
    margin = 2 * radius_m
    layers = map_layers(m, np.concatenate([xy.min(axis=0) - margin, xy.max(axis=0) + margin]))
    return {k[len("map.") :]: v for k, v in layers.items()}


class _Overlay:
    """A screen-fixed part of the frame (texts, the legend) drawn once on a transparent figure
    and blended into each frame: matplotlib's text rendering is most of a frame's time."""

    def __init__(self, size_px: int, draw) -> None:
        fig = Figure(figsize=(size_px / DPI, size_px / DPI), dpi=DPI, facecolor="none")
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_axis_off()
        ax.patch.set_alpha(0.0)
        draw(ax)
        canvas.draw()
        rgba = np.asarray(canvas.buffer_rgba()).astype(np.float32) / 255.0
        rows, cols = np.flatnonzero(rgba[..., 3].any(axis=1)), np.flatnonzero(rgba[..., 3].any(axis=0))
        self.where = (
            (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
            if len(rows)
            else (slice(0), slice(0))
        )
        part = rgba[self.where]
        alpha = part[..., 3:]
        self.premultiplied = part[..., :3] * alpha * 255.0
        self.keep = 1.0 - alpha

    def blend(self, image: np.ndarray) -> None:
        """Blends the overlay into ``image`` (H, W, 3) uint8, in place."""
        sub = image[self.where]
        sub[:] = (sub * self.keep + self.premultiplied + 0.5).astype(np.uint8)


class _Frames:
    """The figure of one episode, redrawn frame by frame."""

    def __init__(self, ep: SavedEpisode, layers: dict[str, np.ndarray], radius_m: float, size_px: int):
        self.ep, self.radius, self.size = ep, radius_m, size_px
        self.fig = Figure(figsize=(size_px / DPI, size_px / DPI), dpi=DPI, facecolor=BACKGROUND)
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.ax = self.fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_axis_off()
        ax.set_facecolor(BACKGROUND)
        self._draw_map(layers)
        if len(ep.route) > 1:
            ax.plot(*ep.route.T, color=ROUTE_COLOR, lw=7, alpha=0.18, solid_capstyle="round", zorder=3)
        expert = ep.expert[:, : AgentState.Y + 1]
        ax.plot(*expert.T, color=EXPERT_COLOR, lw=1.0, ls=(0, (1, 2)), zorder=4)
        (self.trail,) = ax.plot([], [], color=EGO_COLOR, lw=1.6, alpha=0.6, zorder=5)
        self.lights = LineCollection(list(ep.light_bars), linewidths=4.0, capstyle="butt", zorder=6)
        ax.add_collection(self.lights)
        self.agents = PolyCollection([], edgecolors="black", linewidths=0.5, zorder=7)
        ax.add_collection(self.agents)
        self.ego = Polygon(np.zeros((4, 2)), closed=True, fc=EGO_COLOR, ec="black", lw=0.8, zorder=9)
        ax.add_patch(self.ego)
        self.fronts = LineCollection([], colors="black", linewidths=1.6, zorder=10)
        ax.add_collection(self.fronts)
        (self.plan,) = ax.plot(
            [], [], color=PLAN_COLOR, lw=2.4, marker="o", ms=3.5, markevery=(9, 10), zorder=8
        )
        self.marks = ax.scatter(
            [], [], marker="X", s=170, c=FAIL_COLOR, edgecolors="white", linewidths=1.2, zorder=11
        )
        self.events = sorted(
            ((int(e["frame"]), name, e) for name, e in ep.events.items() if e.get("frame") is not None),
            key=lambda x: (x[0], x[1]),
        )
        halo = [patheffects.withStroke(linewidth=2.5, foreground="white")]
        self.mark_labels = [
            ax.text(
                0,
                0,
                "",
                color=FAIL_COLOR,
                fontsize=8,
                fontweight="bold",
                zorder=12,
                visible=False,
                path_effects=halo,
            )
            for _ in self.events
        ]
        self.clock = ax.text(
            0.015, 0.985, "", transform=ax.transAxes, va="top", family="monospace", fontsize=8.5,
            bbox=BOX, zorder=20,
        )  # fmt: skip
        self.fixed = _Overlay(size_px, self._draw_fixed)
        self.banners: dict[int, _Overlay] = {}

    def _draw_fixed(self, ax) -> None:
        """The title and the legend."""
        ep, meta = self.ep, self.ep.meta
        score = meta.get("score")
        title = f"{ep.scenario_id}  |  {meta.get('planner')} ({meta.get('mode')})"
        title += f"  |  score {score:.3f}" if isinstance(score, (int, float)) else ""
        ax.text(0.015, 0.012, title, transform=ax.transAxes, fontsize=7.5, bbox=BOX)
        types = sorted(set(ep.agents.types.tolist()))
        handles = [
            Patch(fc=EGO_COLOR, ec="black", label="ego"),
            *[
                Patch(fc=TYPE_COLORS[AgentType(t)], ec="black", label=AgentType(t).name.lower())
                for t in types
            ],
            Line2D([], [], color=PLAN_COLOR, lw=2.4, marker="o", ms=3.5, label="plan (dots: 1 s)"),
            Line2D([], [], color=EXPERT_COLOR, lw=1.0, ls=(0, (1, 2)), label="logged ego"),
            Line2D([], [], color=ROUTE_COLOR, lw=6, alpha=0.25, label="route"),
        ]
        if self.events:  # only where a metric failed at a frame
            handles.append(Line2D([], [], color=FAIL_COLOR, marker="X", ls="none", ms=8, label="failed here"))
        ax.legend(handles=handles, loc="lower right", fontsize=7, framealpha=0.85, borderaxespad=0.4)

    def _banner(self, k: int) -> _Overlay:
        """The failure banner once the first ``k`` events have happened (cached)."""
        if k not in self.banners:
            lines = []
            for g, name, ev in self.events[:k]:
                what = f": {ev['what']}" if ev.get("what") else ""
                lines.append(f"{name} failed at {g * self.ep.dt:.1f} s{what}")

            def draw(ax) -> None:
                ax.text(
                    0.015, 0.905, "\n".join(lines), transform=ax.transAxes, va="top", fontsize=7.5,
                    color="white", fontweight="bold", bbox=FAIL_BOX, wrap=False,
                )  # fmt: skip

            self.banners[k] = _Overlay(self.size, draw)
        return self.banners[k]

    def _draw_map(self, layers: dict[str, np.ndarray]) -> None:
        ax = self.ax
        areas = _ragged(layers["area_offsets"], layers["area_points"])
        kinds = [AreaKind(int(k)) for k in layers["area_kind"]]
        keep = [i for i, a in enumerate(areas) if len(a) >= 3]
        ax.add_collection(
            PolyCollection(
                [areas[i] for i in keep],
                facecolors=[AREA_FILL[kinds[i]] for i in keep],
                edgecolors="none",
                zorder=0,
            )
        )
        off = layers["offsets"]
        left, right = _ragged(off, layers["left"]), _ragged(off, layers["right"])
        center = _ragged(off, layers["centerline"])
        lane_kind = [LaneKind(int(k)) for k in layers["kind"]]
        polys = [np.concatenate([lf, rt[::-1]]) for lf, rt in zip(left, right)]
        order = sorted(range(len(polys)), key=lambda i: lane_kind[i] in (LaneKind.LANE, LaneKind.CONNECTOR))
        ax.add_collection(
            PolyCollection(
                [polys[i] for i in order],
                facecolors=[LANE_FILL[lane_kind[i]] for i in order],
                edgecolors="none",
                zorder=1,
            )
        )
        roads = [i for i, k in enumerate(lane_kind) if k == LaneKind.LANE]
        ax.add_collection(
            LineCollection(
                [b for i in roads for b in (left[i], right[i])], colors="white", linewidths=0.7, zorder=2
            )
        )
        ax.add_collection(
            LineCollection(
                [center[i] for i in roads], colors="#9a9a9a", linewidths=0.4, linestyles=(0, (4, 6)), zorder=2
            )
        )

    def draw(self, f: int) -> np.ndarray:
        """(H, W, 3) uint8 image of frame ``f``."""
        ep, ax = self.ep, self.ax
        e = ep.ego[f]
        xy = e[: AgentState.Y + 1]
        r = self.radius
        ax.set_xlim(xy[0] - r, xy[0] + r)
        ax.set_ylim(xy[1] - r, xy[1] + r)
        length, width = float(ep.ego_size[0]), float(ep.ego_size[1])
        ego_box = box_corners(xy, e[AgentState.HEADING], length, width)
        self.ego.set_xy(ego_box)
        self.trail.set_data(*ep.ego[: f + 1, : AgentState.Y + 1].T)

        a = ep.agents
        rows = np.flatnonzero(a.valid[:, f])
        boxes = box_corners(a.xy[rows, f], a.heading[rows, f], a.length[rows], a.width[rows])
        self.agents.set_verts(list(boxes))
        self.agents.set_facecolor([TYPE_COLORS.get(AgentType(int(t)), "#7f7f7f") for t in a.types[rows]])
        fronts = np.concatenate([boxes[:, [0, 3]], ego_box[None, [0, 3]]])  # front-left, front-right
        self.fronts.set_segments(list(fronts))

        states = ep.light_states[:, f]
        self.lights.set_color([LIGHT_COLORS.get(TrafficLightState(int(s)), UNKNOWN_LIGHT) for s in states])

        if f < ep.steps:
            plan = ep.plan(f)
            self.plan.set_data(plan[:, 0], plan[:, 1])
        else:
            self.plan.set_data([], [])

        speed = float(np.hypot(e[AgentState.VX], e[AgentState.VY]))
        t_end = (ep.num_frames - 1) * ep.dt
        self.clock.set_text(f"t = {f * ep.dt:4.1f} s / {t_end:.1f} s   frame {f}\nego {speed:4.1f} m/s")

        happened = [ev for ev in self.events if ev[0] <= f]
        self.ego.set_edgecolor(FAIL_COLOR if happened else "black")
        self.ego.set_linewidth(2.2 if happened else 0.8)
        where = np.array([ep.ego[g, : AgentState.Y + 1] for g, _, _ in happened]).reshape(-1, 2)
        self.marks.set_offsets(where)
        placed: list[np.ndarray] = []
        for k, label in enumerate(self.mark_labels):
            label.set_visible(k < len(happened))
            if k < len(happened):
                near = sum(1 for q in placed if np.hypot(*(q - where[k])) < 0.3 * r)
                placed.append(where[k])
                label.set_position((where[k, 0] + 0.05 * r, where[k, 1] + 0.03 * r - 0.07 * r * near))
                label.set_text(SHORT.get(happened[k][1], happened[k][1]))
        self.canvas.draw()
        image = np.asarray(self.canvas.buffer_rgba())[..., :3].copy()
        self.fixed.blend(image)
        if happened:
            self._banner(len(happened)).blend(image)
        return image

    def close(self) -> None:
        self.fig.clear()


def _palette(samples: list[np.ndarray]) -> tuple[Image.Image, bytes]:
    """One 256-colour palette for every frame of an animation, from a few sample frames: a
    P image to map frames with and its palette as bytes (the colours in use first, then distinct
    unused ones: Pillow's GIF writer is slow with a palette that repeats colours)."""
    mosaic = Image.fromarray(np.concatenate(samples))
    q = mosaic.quantize(colors=256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
    table = np.array(q.getpalette() or [], np.uint8).reshape(-1, 3)
    used = sorted(i for _, i in (q.getcolors(256) or []))
    colors = [tuple(c) for c in table[used].tolist()]
    seen = set(colors)
    colors = list(dict.fromkeys(colors))
    i = 0
    while len(colors) < 256:  # pad with colours that no frame uses
        c = (i % 256, (i // 256) % 256, 254 - i % 3)
        i += 1
        if c not in seen:
            seen.add(c)
            colors.append(c)
    raw = np.array(colors, np.uint8).tobytes()
    image = Image.new("P", (1, 1))
    image.putpalette(raw)
    return image, raw


def _write_gif(out: Path, frames: list[np.ndarray], palette: bytes, fps: int) -> None:
    """Write paletted frames (H, W) uint8 indices into ``palette`` as a looping GIF, through
    imageio's Pillow plugin (frames given as L with the palette: the fast path of Pillow)."""
    import imageio.v3 as iio

    duration_ms = 1000.0 / fps
    atomic_write(
        out,
        lambda f: iio.imwrite(
            f, np.stack(frames), extension=".gif", mode="L", palette=palette, duration=duration_ms, loop=0
        ),
    )


def _ffmpeg_writer(out: Path, tmp: Path, fps: int, size: tuple[int, int]):
    """A started-on-first-send generator of imageio-ffmpeg that writes ``tmp``; InputError
    naming ``out`` without ffmpeg."""
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError) as e:
        raise InputError(
            f"--out {out}: an MP4 needs ffmpeg, from the imageio-ffmpeg package ({e}); "
            "install it (pip install imageio-ffmpeg) or write a .gif"
        ) from None
    return imageio_ffmpeg.write_frames(
        str(tmp),
        size,
        fps=fps,
        codec="libx264",
        pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p",
        macro_block_size=16,
    )


def animate_episode(
    episode_file: Path,
    out: Path,
    dataset: Path | None = None,
    fps: int = 10,
    stride: int = 1,
    *,
    radius_m: float = 40.0,
    size_px: int = 560,
) -> Path:
    """Animate the episode saved in ``episode_file`` into ``out``: a GIF (imageio, Pillow), or an
    MP4 (H.264 through imageio-ffmpeg's ffmpeg) when ``out`` ends with ``.mp4``; written through
    a temporary sibling. Frames 0, ``stride``, 2 ``stride``, ... of the episode (frame 0 = t0),
    ``fps`` per second (10 with stride 1: real time); a view ``radius_m`` [m] around the ego,
    ``size_px`` square (a multiple of 16). The map is the one saved with the episode, or with
    ``dataset`` that of the dataset. Returns ``out``; :class:`InputError` for bad input."""
    out = Path(out)
    suffix = _check_args(out, fps, stride)
    if size_px < 64 or size_px % 16:
        raise InputError(f"size_px {size_px}: must be a multiple of 16, at least 64")
    if not radius_m > 0:
        raise InputError(f"radius_m {radius_m}: must be positive")
    ep = load_episode(Path(episode_file))
    layers = _map_from_dataset(ep, Path(dataset), radius_m) if dataset is not None else ep.map
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out {out}: cannot create its folder ({e.strerror or e})") from None
    frames = _Frames(ep, layers, radius_m, size_px)
    index = range(0, ep.num_frames, stride)
    try:
        if suffix == ".gif":
            _gif(frames, index, out, fps)
        else:
            _mp4(frames, index, out, fps, size_px)
    except OSError as e:
        raise InputError(f"--out {out}: cannot write ({e.strerror or e})") from None
    finally:
        frames.close()
    return out


def _gif(frames: _Frames, index: range, out: Path, fps: int) -> None:
    """Draw the frames ``index`` and write them as a GIF with one palette, made from the first,
    middle and last frames (a few extra draws; mapping to a fixed palette is fast)."""
    samples = [frames.draw(f) for f in sorted({index[0], index[len(index) // 2], index[-1]})]
    quantizer, palette = _palette(samples)
    dither = Image.Dither.NONE
    paletted = [
        np.asarray(Image.fromarray(frames.draw(f)).quantize(palette=quantizer, dither=dither)) for f in index
    ]
    _write_gif(out, paletted, palette, fps)


def _mp4(frames: _Frames, index: range, out: Path, fps: int, size_px: int) -> None:
    """Draw the frames ``index`` and stream them to ffmpeg (H.264), into a temporary sibling
    renamed into place."""
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp.mp4")
    writer = _ffmpeg_writer(out, tmp, fps, (size_px, size_px))
    try:
        writer.send(None)
        for f in index:
            writer.send(np.ascontiguousarray(frames.draw(f)))
        writer.close()
        os.replace(tmp, out)
    except BaseException:
        writer.close()
        tmp.unlink(missing_ok=True)
        raise


__all__ = ["animate_episode"]
