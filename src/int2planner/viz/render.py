"""Bird's-eye view of a scenario at t0 (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from int2planner.geometry import box_corners
from int2planner.scenario.containers import Scenario
from int2planner.scenario.lanegraph import route_polyline
from int2planner.scenario.types import AgentType, AreaKind, LaneKind, TrafficLightState
from int2planner.store.dataset import atomic_write

TYPE_COLORS = {
    AgentType.CAR: "#1f77b4",
    AgentType.BUS: "#9467bd",
    AgentType.TRUCK: "#8c564b",
    AgentType.CYCLIST: "#2ca02c",
    AgentType.TRICYCLE: "#bcbd22",
    AgentType.PEDESTRIAN: "#e377c2",
    AgentType.STATIC: "#7f7f7f",
}
EGO_COLOR = "#d62728"
LIGHT_COLORS = {
    TrafficLightState.GREEN: "#2ca02c",
    TrafficLightState.YELLOW: "#ffbf00",
    TrafficLightState.RED: "#d62728",
}


def render_scenario(scenario: Scenario, out: Path, radius_m: float = 70.0, dpi: int = 110) -> None:
    """Write a PNG: map, traffic lights at t0, routes, agents at t0 as oriented boxes coloured by
    type, the ego's history and future."""
    m = scenario.map
    a = scenario.agents
    c = scenario.current_index
    ego = scenario.ego_index
    center = a.xy[ego, c]
    lo, hi = center - radius_m, center + radius_m

    def in_view(pts: np.ndarray) -> bool:
        return bool(np.any(np.all((pts >= lo - 20) & (pts <= hi + 20), axis=1)))

    fig, ax = plt.subplots(figsize=(8, 8))
    ax.set_facecolor("#f4f4f0")
    area_colors = {
        AreaKind.WALKING_AREA: "#d9d4c7",
        AreaKind.CROSSWALK: "#e8e0c8",
        AreaKind.DRIVABLE: "#cfcfcf",
        AreaKind.JUNCTION: "#c4c4c4",
    }
    polys, colors = [], []
    for i in range(len(m.area_ids)):
        p = m.area_polygons[i]
        if in_view(p):
            polys.append(p)
            colors.append(area_colors[AreaKind(int(m.area_kind[i]))])
    ax.add_collection(PolyCollection(polys, facecolors=colors, edgecolors="none", zorder=0))

    lane_fill = {
        LaneKind.LANE: "#c4c4c4",
        LaneKind.CONNECTOR: "#c4c4c4",
        LaneKind.CROSSWALK: "#f0f0f0",
        LaneKind.SIDEWALK: "#d9d4c7",
        LaneKind.BIKE_LANE: "#cfe3cf",
    }
    polys, colors, centre_lines, boundaries = [], [], [], []
    visible = []
    for i in range(m.num_lanes):
        cl = m.centerline[i]
        if not in_view(cl):
            continue
        visible.append(i)
        kind = LaneKind(int(m.kind[i]))
        poly = np.concatenate([m.left_boundary[i], m.right_boundary[i][::-1]])
        polys.append(poly)
        colors.append(lane_fill[kind])
        if kind == LaneKind.LANE:
            centre_lines.append(cl)
            boundaries += [m.left_boundary[i], m.right_boundary[i]]
    ax.add_collection(PolyCollection(polys, facecolors=colors, edgecolors="none", zorder=1))
    ax.add_collection(LineCollection(boundaries, colors="white", linewidths=0.6, zorder=2))
    ax.add_collection(
        LineCollection(centre_lines, colors="#9a9a9a", linewidths=0.4, linestyles=(0, (4, 6)), zorder=2)
    )
    for i in visible:  # crossings: zebra stripes along the centreline
        if m.kind[i] == LaneKind.CROSSWALK:
            ax.plot(*m.centerline[i].T, color="white", lw=5, ls=(0, (0.6, 0.6)), zorder=2)

    lights = scenario.traffic_lights
    for lane, state in zip(lights.lane_index.tolist(), lights.states[:, c].tolist()):
        color = LIGHT_COLORS.get(TrafficLightState(state))
        if color and in_view(m.centerline[lane]):
            # a short bar where the controlled connector starts (the stop line)
            p0, p1 = m.centerline[lane][:2]
            d = (p1 - p0) / max(float(np.linalg.norm(p1 - p0)), 1e-6)
            ax.plot(*np.stack([p0, p0 + 2.5 * d]).T, color=color, lw=3.0, solid_capstyle="butt", zorder=3)

    for k in range(len(scenario.route.secondary)):
        pl = route_polyline(m, scenario.route.secondary[k])
        ax.plot(*pl.T, color="#ff7f0e", lw=2.2, ls=(0, (3, 2)), alpha=0.9, zorder=4)
    primary = route_polyline(m, scenario.route.primary)
    ax.plot(*primary.T, color="#1565c0", lw=6, alpha=0.35, solid_capstyle="round", zorder=4)

    # other agents' futures (faint) and boxes at t0
    for i in range(a.num_agents):
        if i == ego:
            continue
        fut = a.xy[i, c:][a.valid[i, c:]]
        if len(fut) > 1:
            ax.plot(*fut.T, color=TYPE_COLORS[AgentType(int(a.types[i]))], lw=0.8, alpha=0.45, zorder=5)
    present = np.flatnonzero(a.valid[:, c])
    corners = box_corners(a.xy[present, c], a.heading[present, c], a.length[present], a.width[present])
    face = [EGO_COLOR if i == ego else TYPE_COLORS[AgentType(int(a.types[i]))] for i in present]
    ax.add_collection(PolyCollection(corners, facecolors=face, edgecolors="black", linewidths=0.5, zorder=7))
    # heading ticks
    for i, cc in zip(present, corners):
        front = (cc[0] + cc[1]) / 2
        ax.plot([a.xy[i, c, 0], front[0]], [a.xy[i, c, 1], front[1]], color="black", lw=0.6, zorder=8)

    hist = a.xy[ego, : c + 1]
    fut = a.xy[ego, c:]
    ax.plot(*hist.T, color="#444444", lw=2.0, zorder=6)
    ax.plot(*fut.T, color=EGO_COLOR, lw=2.0, zorder=6)
    ax.scatter(*fut[10::10].T, s=9, color=EGO_COLOR, zorder=6)  # one dot a second
    dest = scenario.route.destination
    if np.all((dest >= lo) & (dest <= hi)):
        ax.scatter(*dest, marker="*", s=160, color="#1565c0", edgecolors="black", zorder=9)

    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    title = scenario.scenario_id
    if scenario.types:
        title += "\n" + ", ".join(scenario.types)
    ax.set_title(title, fontsize=8)
    handles = [
        Patch(color=EGO_COLOR, label="ego"),
        *[
            Patch(color=col, label=t.name.lower())
            for t, col in TYPE_COLORS.items()
            if t in set(a.types.tolist())
        ],
        Line2D([], [], color="#444444", lw=2, label="ego history (2 s)"),
        Line2D([], [], color=EGO_COLOR, lw=2, label="ego future (dots: 1 s)"),
        Line2D([], [], color="#1565c0", lw=6, alpha=0.35, label="primary route"),
        Line2D([], [], color="#ff7f0e", lw=2, ls="--", label="secondary routes"),
    ]
    ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.85)
    fig.tight_layout()
    try:  # through a temporary sibling: a failed render leaves no half-written image
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(out, lambda f: fig.savefig(f, dpi=dpi, format="png"))
    finally:
        plt.close(fig)
