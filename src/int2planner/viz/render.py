"""Bird's-eye view of a scenario at t0 (matplotlib, no display needed), with a planner's proposal.

Without a plan: the map, traffic lights at t0, routes, the agents at t0 as oriented boxes coloured
by type, the ego's history and logged future, the other agents' logged futures. With a
:class:`~int2planner.viz.plans.ScenarioPlan` of the learned planner, the paper's Fig. 4: the route
intention points (primary route: red stars, secondary routes: blue stars; those of the most
confident modes larger and labelled with their confidence), the three most confident plans (the
best one boldest), the other agents' predicted modes (alpha: probability) and, dashed, the
ego's logged future for comparison. A planner with one trajectory has that plan drawn alone.

The view fits what matters (the ego's history and logged future, the drawn plans and intention
points of the drawn modes, the agents near the ego) unless a fixed ``radius_m`` is given; the
legend lists only what was drawn in view. :func:`render_scenario` returns a
:class:`RenderSummary` of what it drew.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.patheffects as pe
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import to_rgba
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from int2planner.geometry import arc_length, box_corners, interp_polyline
from int2planner.scenario.containers import Scenario
from int2planner.scenario.lanegraph import route_polyline
from int2planner.scenario.types import AgentType, AreaKind, LaneKind, TrafficLightState
from int2planner.store.dataset import atomic_write
from int2planner.viz.plans import CLUSTER_ROUTE, NO_ROUTE, ScenarioPlan

TYPE_COLORS = {
    AgentType.CAR: "#6fa8dc",
    AgentType.BUS: "#9467bd",
    AgentType.TRUCK: "#8c564b",
    AgentType.CYCLIST: "#2ca02c",
    AgentType.TRICYCLE: "#bcbd22",
    AgentType.PEDESTRIAN: "#e040fb",
    AgentType.STATIC: "#7f7f7f",
}
EGO_COLOR = "#0d2f7a"  # deep blue, as the paper's ego; no red of the lights or the stars
HISTORY_COLOR = "#4d4d4d"
LOGGED_COLOR = "#111111"
LIGHT_COLORS = {
    TrafficLightState.GREEN: "#00b050",
    TrafficLightState.YELLOW: "#ffc000",
    TrafficLightState.RED: "#ff1a1a",
}
PRIMARY_COLOR = "#d7191c"  # primary route band and its intention points
SECONDARY_COLOR = "#1f78b4"  # secondary routes and their intention points
CLUSTER_COLOR = "#7b3294"  # cluster intention points (a model without route intentions)
PLAN_COLORS = ("#ff6d00", "#ffd000", "#fff59d")  # most confident first
PLAN_WIDTHS = (3.4, 1.8, 1.8)
SINGLE_PLAN_COLOR = "#ff6d00"
DESTINATION_COLOR = "#1b5e20"

LOGGED_LABEL = "ego logged future (dots: 1 s, o: end)"

TOP_PLANS = 3
NEAR_AGENT_M = 20.0  # agents this close to the ego at t0 are kept in the fitted view
FIT_MARGIN_M = 8.0
MIN_HALF_VIEW_M = 20.0
MAX_ASPECT = 1.6  # a fitted view is at most this much wider than high (or higher than wide)
AXES_HEIGHT_IN = 7.0
LIGHT_STUB_M = 4.0  # a light is drawn over the first metres of the lane it controls


@dataclass(frozen=True)
class RenderSummary:
    """What :func:`render_scenario` drew.

    - ``path``: the PNG; ``view``: (xmin, xmax, ymin, ymax) [m] of the axes;
    - ``legend_labels``: the legend's entries, in order;
    - ``planner``: the planner's name or None; ``plan_labels``: the drawn plans' legend labels,
      most confident first; ``plan_confidences``: their confidences (empty for a planner with one
      trajectory);
    - ``num_primary_intentions`` / ``num_secondary_intentions`` / ``num_cluster_intentions``:
      intention points drawn as red, blue and purple stars (``num_intention_points``: all);
    - ``num_predicted_agents``: agents whose predicted modes were drawn;
    - ``light_states``: the traffic light states drawn (names, e.g. ``("red", "green")``).
    """

    path: Path
    view: tuple[float, float, float, float]
    legend_labels: tuple[str, ...]
    planner: str | None = None
    plan_labels: tuple[str, ...] = ()
    plan_confidences: tuple[float, ...] = ()
    num_primary_intentions: int = 0
    num_secondary_intentions: int = 0
    num_cluster_intentions: int = 0
    num_predicted_agents: int = 0
    light_states: tuple[str, ...] = ()

    @property
    def num_intention_points(self) -> int:
        return self.num_primary_intentions + self.num_secondary_intentions + self.num_cluster_intentions


def _valid_xy(scenario: Scenario, row: int, lo: int, hi: int) -> np.ndarray:
    a = scenario.agents
    return a.xy[row, lo:hi][a.valid[row, lo:hi]]


def fit_view(
    scenario: Scenario, plan: ScenarioPlan | None = None, radius_m: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(lo (2,), hi (2,)) of the view [m]: the square of half-width ``radius_m`` around the ego at
    t0 when given, else the box around the ego's history and logged future, the plans that are
    drawn (and their intention points) and the agents within ``NEAR_AGENT_M`` of the ego, with a
    margin, at least ``2 * MIN_HALF_VIEW_M`` wide and high, and widened along its short side to an
    aspect ratio of at most ``MAX_ASPECT``."""
    a = scenario.agents
    c, ego = scenario.current_index, scenario.ego_index
    center = a.xy[ego, c].astype(np.float64)
    if radius_m is not None:
        return center - radius_m, center + radius_m
    pts = [center[None], _valid_xy(scenario, ego, 0, a.num_steps)]
    if plan is not None:
        top = plan.ranked(TOP_PLANS)
        pts.append(plan.plans[top].reshape(-1, 2))
        if plan.intention_points is not None:
            pts.append(plan.intention_points[top])
    present = np.flatnonzero(a.valid[:, c])
    near = present[np.linalg.norm(a.xy[present, c] - center, axis=1) <= NEAR_AGENT_M]
    pts.append(a.xy[near, c])
    allp = np.concatenate([p.reshape(-1, 2) for p in pts]).astype(np.float64)
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    lo, hi = allp.min(0) - FIT_MARGIN_M, allp.max(0) + FIT_MARGIN_M
    mid = (lo + hi) / 2
    half = np.maximum((hi - lo) / 2, MIN_HALF_VIEW_M)
    half = np.maximum(half, half[::-1] / MAX_ASPECT)
    return mid - half, mid + half


def _outline(width: float, alpha: float = 0.7) -> list:
    return [pe.Stroke(linewidth=width, foreground="black", alpha=alpha), pe.Normal()]


def render_scenario(
    scenario: Scenario,
    out: Path,
    radius_m: float | None = None,
    dpi: int = 110,
    plan: ScenarioPlan | None = None,
) -> RenderSummary:
    """Write a PNG of ``scenario`` at t0 (with ``plan``'s proposal when given) and return what
    was drawn. ``radius_m``: a fixed view half-width around the ego; default: fitted."""
    m = scenario.map
    a = scenario.agents
    c = scenario.current_index
    ego = scenario.ego_index
    lo, hi = fit_view(scenario, plan, radius_m)

    def in_view(pts: np.ndarray, pad: float = 20.0) -> bool:
        pts = np.asarray(pts).reshape(-1, 2)
        return bool(np.any(np.all((pts >= lo - pad) & (pts <= hi + pad), axis=1)))

    legend: dict[str, object] = {}  # label -> handle, in drawing order of importance

    aspect = float((hi[0] - lo[0]) / (hi[1] - lo[1]))
    fig, ax = plt.subplots(figsize=(AXES_HEIGHT_IN * aspect + 3.6, AXES_HEIGHT_IN + 1.0))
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

    # traffic lights at t0: the first metres of each controlled lane in the light's colour
    lights = scenario.traffic_lights
    drawn_states: set[TrafficLightState] = set()
    for lane, state in zip(lights.lane_index.tolist(), lights.states[:, c].tolist()):
        st = TrafficLightState(int(state))
        color = LIGHT_COLORS.get(st)
        cl = m.centerline[lane]
        if color is None or len(cl) < 2 or not in_view(cl[:1], pad=0.0):
            continue
        s = arc_length(cl)
        stub = interp_polyline(cl, s, np.linspace(0.0, min(LIGHT_STUB_M, float(s[-1])), 6))
        ax.plot(
            *stub.T, color=color, lw=3.6, solid_capstyle="butt", zorder=3, path_effects=_outline(5.2, 0.8)
        )
        drawn_states.add(st)
    for st in (TrafficLightState.RED, TrafficLightState.YELLOW, TrafficLightState.GREEN):
        if st in drawn_states:
            label = f"traffic light: {st.name.lower()}"
            legend[label] = Line2D(
                [], [], color=LIGHT_COLORS[st], lw=3.6, path_effects=_outline(5.2, 0.8), label=label
            )

    # routes: secondary ones first (under the primary), dashed blue; the primary a red band
    sec_drawn = False
    for k in range(len(scenario.route.secondary)):
        pl = route_polyline(m, scenario.route.secondary[k])
        if len(pl) > 1 and in_view(pl, pad=0.0):
            ax.plot(*pl.T, color=SECONDARY_COLOR, lw=2.0, ls=(0, (4, 2.5)), alpha=0.75, zorder=4)
            sec_drawn = True
    primary = route_polyline(m, scenario.route.primary)
    if len(primary) > 1 and in_view(primary, pad=0.0):
        ax.plot(*primary.T, color=PRIMARY_COLOR, lw=7, alpha=0.22, solid_capstyle="round", zorder=4.5)
        legend["primary route"] = Line2D([], [], color=PRIMARY_COLOR, lw=7, alpha=0.22, label="primary route")
    if sec_drawn:
        legend["secondary routes"] = Line2D(
            [], [], color=SECONDARY_COLOR, lw=2.0, ls=(0, (4, 2.5)), alpha=0.75, label="secondary routes"
        )

    # other agents: predicted modes (alpha: probability) when the planner made them, else the logs
    n_pred = 0
    if plan is not None and plan.predictions is not None and plan.prediction_agents is not None:
        for row, modes, probs in zip(
            plan.prediction_agents.tolist(), plan.predictions, plan.prediction_scores
        ):
            if row == ego or not in_view(a.xy[row, c][None], pad=0.0):
                continue
            color = TYPE_COLORS[AgentType(int(a.types[row]))]
            segs = list(modes)
            alphas = np.clip(0.08 + 0.92 * np.asarray(probs, np.float64), 0.08, 1.0)
            rgba = [to_rgba(color, float(al)) for al in alphas]
            ax.add_collection(LineCollection(segs, colors=rgba, linewidths=1.1, zorder=5))
            n_pred += 1
        if n_pred:
            legend["predicted modes (alpha: probability)"] = Line2D(
                [], [], color=TYPE_COLORS[AgentType.CAR], lw=1.1, label="predicted modes (alpha: probability)"
            )
    else:
        futs = []
        for i in range(a.num_agents):
            if i == ego:
                continue
            fut = _valid_xy(scenario, i, c, a.num_steps)
            if len(fut) > 1 and in_view(fut, pad=0.0):
                futs.append((fut, TYPE_COLORS[AgentType(int(a.types[i]))]))
        for fut, color in futs:
            ax.plot(*fut.T, color=color, lw=0.8, alpha=0.45, zorder=5)
        if futs:
            legend["agents' logged futures"] = Line2D(
                [], [], color=TYPE_COLORS[AgentType.CAR], lw=0.8, alpha=0.6, label="agents' logged futures"
            )

    # agents at t0: oriented boxes (pedestrians: outlined dots, visible at any zoom)
    present = np.flatnonzero(a.valid[:, c])
    present = present[np.all((a.xy[present, c] >= lo - 15) & (a.xy[present, c] <= hi + 15), axis=1)]
    if ego not in present:
        present = np.append(present, ego)
    all_corners = box_corners(a.xy[present, c], a.heading[present, c], a.length[present], a.width[present])
    seen = np.any(np.all((all_corners >= lo) & (all_corners <= hi), axis=2), axis=1)  # (N,) in view
    is_ped = (a.types[present] == AgentType.PEDESTRIAN) & (present != ego)
    peds = present[is_ped].tolist()
    boxes = present[~is_ped].tolist()
    corners = all_corners[~is_ped]
    face = [EGO_COLOR if i == ego else TYPE_COLORS[AgentType(int(a.types[i]))] for i in boxes]
    ax.add_collection(PolyCollection(corners, facecolors=face, edgecolors="black", linewidths=0.6, zorder=8))
    for i, cc in zip(boxes, corners):  # heading ticks
        front = (cc[0] + cc[1]) / 2
        tick = "white" if i == ego else "black"
        ax.plot([a.xy[i, c, 0], front[0]], [a.xy[i, c, 1], front[1]], color=tick, lw=0.8, zorder=8.5)
    if peds:
        ax.scatter(
            *a.xy[peds, c].T,
            s=42,
            color=TYPE_COLORS[AgentType.PEDESTRIAN],
            edgecolors="black",
            linewidths=0.9,
            zorder=9,
        )
    legend["ego"] = Patch(facecolor=EGO_COLOR, edgecolor="black", label="ego")
    drawn_types = {int(a.types[i]) for i, v in zip(present, seen) if i != ego and v}
    for t, col in TYPE_COLORS.items():
        if int(t) not in drawn_types:
            continue
        if t == AgentType.PEDESTRIAN:
            legend["pedestrian"] = Line2D(
                [], [], ls="", marker="o", ms=7, color=col, mec="black", mew=0.9, label="pedestrian"
            )
        else:
            legend[t.name.lower()] = Patch(facecolor=col, edgecolor="black", label=t.name.lower())

    # the ego: history, logged future (dashed, dots every second)
    hist = _valid_xy(scenario, ego, 0, c + 1)
    fut = _valid_xy(scenario, ego, c, a.num_steps)
    if len(hist) > 1:
        ax.plot(*hist.T, color=HISTORY_COLOR, lw=2.2, zorder=6, solid_capstyle="round")
        legend["ego history"] = Line2D([], [], color=HISTORY_COLOR, lw=2.2, label="ego history")
    if len(fut) > 1:
        # above the plans, to compare with them
        ax.plot(*fut.T, color=LOGGED_COLOR, lw=1.5, ls=(0, (5, 3)), zorder=12.5)
        ax.scatter(*fut[10::10].T, s=10, color=LOGGED_COLOR, zorder=12.5)
        ax.scatter(  # its end, an open circle (also where a standing ego stays)
            *fut[-1], s=46, facecolors="none", edgecolors=LOGGED_COLOR, linewidths=1.4, zorder=12.6
        )
        legend[LOGGED_LABEL] = Line2D(
            [],
            [],
            color=LOGGED_COLOR,
            lw=1.6,
            ls=(0, (5, 3)),
            marker="o",
            ms=3,
            label=LOGGED_LABEL,
        )

    # the plan(s) and intention points
    plan_labels: list[str] = []
    confidences: list[float] = []
    counts = {0: 0, 1: 0, CLUSTER_ROUTE: 0}
    star_labels: list[tuple[np.ndarray, str, int, str]] = []  # point, text, rank, plan colour
    if plan is not None:
        top = plan.ranked(TOP_PLANS)
        origin = a.xy[ego, c][None].astype(np.float64)
        routes = plan.intention_route
        if plan.intention_points is not None and routes is not None:
            groups = (  # legend order; drawn secondary first, under the primary
                (routes == 0, PRIMARY_COLOR, "primary intention points", 0, 10.2),
                (routes > 0, SECONDARY_COLOR, "secondary intention points", 1, 10.0),
                (routes == CLUSTER_ROUTE, CLUSTER_COLOR, "cluster intention points", CLUSTER_ROUTE, 10.1),
            )
            for mask, color, label, key, z in groups:
                if not mask.any():
                    continue
                pts = plan.intention_points[mask]
                ax.scatter(
                    *pts.T, marker="*", s=70, color=color, edgecolors="white", linewidths=0.5, zorder=z
                )
                counts[key] = int(mask.sum())
                if in_view(pts, pad=0.0):
                    legend[label] = Line2D(
                        [], [], ls="", marker="*", ms=10, color=color, mec="white", mew=0.5, label=label
                    )
        for rank, k in enumerate(top.tolist()):
            xy = np.concatenate([origin, plan.plans[k]])
            if plan.scores is not None:
                score = float(plan.scores[k])
                label = f"plan {rank + 1} ({score:.2f})"
                color, width = PLAN_COLORS[rank], PLAN_WIDTHS[rank]
                confidences.append(score)
            else:
                score = None
                label = f"{plan.planner} plan"
                color, width = SINGLE_PLAN_COLOR, PLAN_WIDTHS[0]
            z = 12 - rank * 0.1
            effects = _outline(width + 1.6, 0.6)
            ax.plot(*xy.T, color=color, lw=width, zorder=z, solid_capstyle="round", path_effects=effects)
            ax.scatter(  # its end (also where a standing plan is)
                *xy[-1], s=14 + 6 * width, color=color, edgecolors="black", linewidths=0.8, zorder=z + 0.05
            )
            legend[label] = Line2D([], [], color=color, lw=width, path_effects=effects, label=label)
            plan_labels.append(label)
            if plan.intention_points is None or routes is None or routes[k] == NO_ROUTE:
                continue
            r = int(routes[k])
            star = CLUSTER_COLOR if r == CLUSTER_ROUTE else (PRIMARY_COLOR if r == 0 else SECONDARY_COLOR)
            p = plan.intention_points[k]
            ax.scatter(
                *p,
                marker="*",
                s=420 if rank == 0 else 260,
                color=star,
                edgecolors="black",
                linewidths=0.9,
                zorder=13,
            )
            if score is not None:
                star_labels.append((p, f"{score:.2f}", rank, color))

    dest = scenario.route.destination
    if np.all((dest >= lo) & (dest <= hi)):
        ax.scatter(
            *dest, marker="X", s=110, color=DESTINATION_COLOR, edgecolors="white", linewidths=0.8, zorder=9
        )
        legend["destination"] = Line2D(
            [], [], ls="", marker="X", ms=9, color=DESTINATION_COLOR, mec="white", label="destination"
        )

    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    title = scenario.scenario_id
    if scenario.types:
        title += "\n" + ", ".join(scenario.types)
    if plan is not None:
        title += f"\nplanner: {plan.planner}"
    ax.set_title(title, fontsize=8)
    order = _legend_order(legend)
    leg = ax.legend(
        handles=[legend[k] for k in order],
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize=8,
        framealpha=0.95,
        borderaxespad=0.0,
    )
    labels = tuple(t.get_text() for t in leg.get_texts())
    fig.tight_layout()
    _label_stars(ax, star_labels)  # after the layout: it places labels in points on the page
    try:  # through a temporary sibling: a failed render leaves no half-written image
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(out, lambda f: fig.savefig(f, dpi=dpi, format="png"))
    finally:
        plt.close(fig)
    return RenderSummary(
        path=out,
        view=(float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])),
        legend_labels=labels,
        planner=None if plan is None else plan.planner,
        plan_labels=tuple(plan_labels),
        plan_confidences=tuple(confidences),
        num_primary_intentions=counts[0],
        num_secondary_intentions=counts[1],
        num_cluster_intentions=counts[CLUSTER_ROUTE],
        num_predicted_agents=n_pred,
        light_states=tuple(
            s.name.lower()
            for s in (TrafficLightState.RED, TrafficLightState.YELLOW, TrafficLightState.GREEN)
            if s in drawn_states
        ),
    )


# where a star's confidence goes, in points from the star: right above first, then around it
_LABEL_OFFSETS = ((8, 5), (8, -17), (-38, 5), (-38, -17), (8, 19), (-38, 19), (8, -31), (-38, -31))
_LABEL_SIZE = (32.0, 13.0)  # [points] a label's box, roughly


def _label_stars(ax, labels: list[tuple[np.ndarray, str, int, str]]) -> None:
    """The confidence of each labelled intention point next to it, where no other label is."""
    if not labels:
        return
    to_pt = 72.0 / ax.figure.dpi
    taken: list[tuple[float, float, float, float]] = []
    w, h = _LABEL_SIZE
    for p, text, rank, color in labels:
        x, y = ax.transData.transform(p) * to_pt
        choice = _LABEL_OFFSETS[0]
        for dx, dy in _LABEL_OFFSETS:
            box = (x + dx, y + dy, x + dx + w, y + dy + h)
            if all(box[2] <= t[0] or box[0] >= t[2] or box[3] <= t[1] or box[1] >= t[3] for t in taken):
                choice = (dx, dy)
                break
        taken.append((x + choice[0], y + choice[1], x + choice[0] + w, y + choice[1] + h))
        ax.annotate(
            text,
            p,
            xytext=choice,
            textcoords="offset points",
            fontsize=9 if rank == 0 else 8,
            fontweight="bold" if rank == 0 else "normal",
            zorder=14,
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": color, "lw": 1.2, "alpha": 0.92},
        )


_LEGEND_FIRST = ("ego", "ego history", LOGGED_LABEL)


def _legend_order(legend: dict[str, object]) -> list[str]:
    """Ego first, then the plans and intention points, then the scene."""
    keys = list(legend)
    plans = [k for k in keys if k.startswith("plan ") or k.endswith(" plan")]
    stars = [k for k in keys if k.endswith("intention points")]
    first = [k for k in _LEGEND_FIRST if k in legend]
    rest = [k for k in keys if k not in first and k not in plans and k not in stars]
    return first + plans + stars + rest


__all__ = ["RenderSummary", "fit_view", "render_scenario"]
