"""A static HTML report of ``simulate`` (closed loop) and ``evaluate`` (open loop) result files.

:func:`build_report` writes ``OUT/index.html``, one self-contained page (its CSS, JavaScript,
data and SVG plots are inline: it opens from disk, offline, with no server and no request), and,
where episodes were recorded, animations under ``OUT/episodes/<run>/<scenario>.gif`` that the
page links relatively. The page has

1. a summary table: scenarios, failures, the score and every metric mean, one column per file;
2. the per scenario type table (the results' ``by_type``), for a metric picked from a list;
3. the per-scenario table (``per_scenario`` and ``failed``): one row per run and scenario, sorted
   by a click on a header, filtered by an id/type substring, by run and by 'only failed'; a click
   on a row shows its details (the error of a failed one, ``details``, timing, the same scenario
   in the other runs, its animation);
4. plots: per run the histogram of the per-scenario scores, and per metric the pass rates.

Episodes: a result lists its recorded episode files in any of ``per_scenario[i]["episode"]`` /
``failed[i]["episode"]``, ``episodes`` (scenario id -> file) or ``settings["episodes_dir"]`` (a
folder holding ``<id>.<ext>`` or ``<safe id>.<ext>``); relative paths are taken from the result
file's folder. Each chosen episode (:func:`choose_animated`) is drawn by an ``animate`` callable,
by default :func:`int2planner.viz.animate.animate_episode` where that module exists. Pictures
already in ``OUT/episodes/<run>/`` (``.gif``, ``.png``, ``.svg``, ``.webp``) are linked as well.
"""

from __future__ import annotations

import html
import json
import math
import re
import shutil
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import resources
from pathlib import Path
from typing import Any

from int2planner.errors import InputError

Animator = Callable[..., Any]  # animate(episode_file, out, dataset=...) -> Path of the picture written

DEFAULT_LOWEST = 3  # animated by default per run: every failed scenario and this many lowest-scoring
PICTURE_SUFFIXES = (".gif", ".webp", ".png", ".svg")
EPISODE_FOLDER = "episodes"

# Known metrics: label, and whether lower is better. Others are shown by their key.
LABELS = {
    "score": "score",
    "no_ego_at_fault_collisions": "no at-fault collisions",
    "drivable_area_compliance": "drivable area compliance",
    "driving_direction_compliance": "driving direction compliance",
    "ego_is_making_progress": "making progress",
    "ego_progress": "ego progress",
    "time_to_collision_within_bound": "TTC within bound",
    "speed_limit_compliance": "speed limit compliance",
    "ego_is_comfortable": "comfortable",
    "ols": "OLS",
    "plan_ade": "plan ADE [m]",
    "plan_fde": "plan FDE [m]",
    "miss_rate": "miss rate",
    "pred_minade6": "prediction minADE6 [m]",
    "pred_minfde6": "prediction minFDE6 [m]",
}
# Continuous scores: no pass rate (the others pass at 1, or at 0 where lower is better).
CONTINUOUS = {"ego_progress", "ols", "plan_ade", "plan_fde", "pred_minade6", "pred_minfde6", "score"}
LOWER_BETTER = {"plan_ade", "plan_fde", "miss_rate", "miss", "pred_minade6", "pred_minfde6"}
OPEN_LOOP_KEYS = ("ols", "plan_ade", "plan_fde", "miss_rate", "pred_minade6", "pred_minfde6")
NOT_METRICS = {
    "id",
    "types",
    "steps",
    "wall_s",
    "error",
    "episode",
    "episode_error",
}  # per-scenario keys shown as details
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")


@dataclass
class ScenarioRow:
    """One scenario of one run: its metric values (None where failed), error and episode."""

    id: str
    types: list[str]
    values: dict[str, float | None]
    error: str | None = None
    info: dict[str, Any] = field(default_factory=dict)
    episode: Path | None = None
    picture: str | None = None  # relative to the report folder

    @property
    def failed(self) -> bool:
        return self.error is not None


@dataclass
class Run:
    """One result file, normalised over closed and open loop."""

    path: Path
    kind: str  # "closed" or "open"
    planner: str
    mode: str
    score_key: str  # "score" (closed loop) or "ols" (open loop)
    keys: list[str]  # the metrics, score first
    summary: dict[str, float | None]
    scenarios: int
    scored: int
    by_type: dict[str, dict[str, Any]]
    rows: list[ScenarioRow]
    has_per_scenario: bool
    settings: dict[str, Any]
    extra: dict[str, Any]
    label: str = ""
    slug: str = ""
    color: str = "#1f77b4"


# -- reading ---------------------------------------------------------------------------------------


def safe_name(text: str) -> str:
    """A file name for ``text``: unsafe characters become ``_``, with a short hash where any did."""
    name = re.sub(r"[^A-Za-z0-9._-]", "_", text).strip("._") or "x"
    if name != text:
        name = f"{name[:80]}-{zlib.crc32(text.encode()):08x}"
    return name


def load_result(path: Path) -> dict[str, Any]:
    """The result JSON at ``path``, or :class:`InputError` (missing, not JSON, not a result)."""
    if not path.is_file():
        raise InputError(f"{path}: no such result file")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise InputError(f"{path}: not JSON ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict) or not isinstance(data.get("planner"), str):
        raise InputError(f"{path}: not a result of int2planner simulate or evaluate (no 'planner')")
    closed = isinstance(data.get("metrics"), dict) and "score" in data
    if not closed and "ols" not in data:
        raise InputError(f"{path}: not a result of int2planner simulate or evaluate (no 'score' nor 'ols')")
    for key, kind in (("by_type", dict), ("failed", list), ("per_scenario", list)):
        if key in data and not isinstance(data[key], kind):
            raise InputError(f"{path}: '{key}' is not a {kind.__name__}")
    for key in ("per_scenario", "failed"):
        for i, e in enumerate(data.get(key, [])):
            if not isinstance(e, dict) or not isinstance(e.get("id"), str):
                raise InputError(f"{path}: {key}[{i}] is not an object with a string 'id'")
    return data


def _num(v: Any) -> float | None:
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, int | float) and math.isfinite(v):
        return float(v)
    return None


def _resolve(base: Path, p: Any) -> Path | None:
    if not isinstance(p, str) or not p:
        return None
    q = Path(p).expanduser()
    if q.is_absolute():
        return q
    return base / q if (base / q).exists() or not q.exists() else q


def episode_files(data: dict[str, Any], base: Path) -> dict[str, Path]:
    """Scenario id -> recorded episode file of a result (module docstring), existing files only."""
    found: dict[str, Path] = {}
    settings = data.get("settings") if isinstance(data.get("settings"), dict) else {}
    folder = _resolve(base, settings.get("episodes_dir"))
    ids = [e["id"] for key in ("per_scenario", "failed") for e in data.get(key, [])]
    if folder is not None and folder.is_dir():
        by_stem: dict[str, Path] = {}
        for f in sorted(folder.iterdir()):
            if f.is_file() and not f.name.startswith("."):
                stem = f.name.split(".", 1)[0]
                by_stem.setdefault(stem, f)
        for sid in ids:
            f = by_stem.get(sid) or by_stem.get(safe_name(sid))
            if f is not None:
                found[sid] = f
    mapping = data.get("episodes")
    if isinstance(mapping, dict):
        for sid, p in mapping.items():
            if (f := _resolve(base, p)) is not None:
                found[str(sid)] = f
    for key in ("per_scenario", "failed"):
        for e in data.get(key, []):
            if (f := _resolve(base, e.get("episode"))) is not None:
                found[e["id"]] = f
    return {sid: f for sid, f in found.items() if f.is_file()}


def parse_run(path: Path, data: dict[str, Any]) -> Run:
    """A :class:`Run` from a result loaded by :func:`load_result`."""
    closed = isinstance(data.get("metrics"), dict) and "score" in data
    if closed:
        keys = ["score", *[str(k) for k in data["metrics"]]]
        summary = {"score": _num(data["score"]), **{str(k): _num(v) for k, v in data["metrics"].items()}}
    else:
        keys = [k for k in OPEN_LOOP_KEYS if k in data]
        summary = {k: _num(data[k]) for k in keys}
    score_key = "score" if closed else "ols"
    per = data.get("per_scenario")
    entries = per if isinstance(per, list) else []
    extra_keys: list[str] = []
    for e in entries:  # metrics a per-scenario entry has beyond the summary's (in first-seen order)
        for k, v in e.items():
            new = k not in NOT_METRICS and k not in keys and k not in extra_keys
            if new and _num(v) is not None and not (k == "miss" and "miss_rate" in keys):
                extra_keys.append(k)
    keys = keys + extra_keys
    episodes = episode_files(data, path.parent)
    rows: list[ScenarioRow] = []
    for e in entries:
        values = {k: _num(e.get(k)) for k in keys}
        if "miss_rate" in keys and values["miss_rate"] is None and "miss" in e:
            values["miss_rate"] = _num(e["miss"])
        info = {k: v for k, v in e.items() if k not in keys and k not in ("id", "types", "episode")}
        rows.append(ScenarioRow(e["id"], [str(t) for t in e.get("types", [])], values, None, info))
    for e in data.get("failed", []):
        info = {k: v for k, v in e.items() if k not in ("id", "types", "error", "episode")}
        rows.append(
            ScenarioRow(
                e["id"],
                [str(t) for t in e.get("types", [])],
                dict.fromkeys(keys),
                str(e.get("error") or "failed"),
                info,
            )
        )
    for r in rows:
        r.episode = episodes.get(r.id)
    by_type: dict[str, dict[str, Any]] = {}
    for t, s in (data.get("by_type") or {}).items():
        if isinstance(s, dict):
            vals = s.get("metrics") if closed and isinstance(s.get("metrics"), dict) else s
            by_type[str(t)] = {
                "scenarios": s.get("scenarios"),
                "scored": s.get("scored"),
                "values": {k: _num(s.get("score")) if k == "score" else _num(vals.get(k)) for k in keys},
            }
    n_failed = len(data.get("failed", []))
    scenarios = int(_num(data.get("scenarios")) or len(rows))
    scored = int(_num(data.get("scored")) or max(scenarios - n_failed, 0))
    settings = data["settings"] if isinstance(data.get("settings"), dict) else {}
    extra = {k: data[k] for k in ("wall_s", "steps_per_s", "time_share") if k in data}
    return Run(
        path=path,
        kind="closed" if closed else "open",
        planner=data["planner"],
        mode=str(data.get("mode") or settings.get("mode") or ("" if closed else "open loop")),
        score_key=score_key,
        keys=keys,
        summary=summary,
        scenarios=scenarios,
        scored=scored,
        by_type=by_type,
        rows=rows,
        has_per_scenario=isinstance(per, list),
        settings=settings,
        extra=extra,
    )


def _name_runs(runs: list[Run]) -> None:
    """Unique labels and slugs, and a colour per planner (its modes in lighter shades)."""
    labels = [f"{r.planner} · {r.mode}" if r.mode else r.planner for r in runs]
    for i, r in enumerate(runs):
        r.label = labels[i] if labels.count(labels[i]) == 1 else f"{labels[i]} ({r.path.stem})"
    slugs: set[str] = set()
    for i, r in enumerate(runs):
        parts = [r.planner, *r.mode.split()] + ([r.path.stem] if r.label != labels[i] else [])
        slug = safe_name("_".join(parts))
        if slug in slugs:
            slug = f"{slug}-{i}"
        slugs.add(slug)
        r.slug = slug
    planners = list(dict.fromkeys(r.planner for r in runs))
    seen: dict[str, int] = {}
    for r in runs:
        base = PALETTE[planners.index(r.planner) % len(PALETTE)]
        k = seen.get(r.planner, 0)
        seen[r.planner] = k + 1
        r.color = _mix(base, (0.0, 0.45, 0.25, 0.6)[k % 4])


def _mix(color: str, white: float) -> str:
    rgb = [int(color[i : i + 2], 16) for i in (1, 3, 5)]
    return "#" + "".join(f"{round(c + (255 - c) * white):02x}" for c in rgb)


# -- episodes --------------------------------------------------------------------------------------


def default_animator() -> Animator | None:
    """:func:`int2planner.viz.animate.animate_episode`, or None where that module is not there."""
    try:
        from int2planner.viz.animate import animate_episode
    except ImportError:
        return None
    return animate_episode


def choose_animated(run: Run, limit: int | None) -> list[ScenarioRow]:
    """The rows with an episode to animate: failed ones first, then the lowest scores; at most
    ``limit`` (None: every failed one and the :data:`DEFAULT_LOWEST` lowest-scoring)."""
    with_ep = [r for r in run.rows if r.episode is not None]
    failed = [r for r in with_ep if r.failed]
    scored = sorted(
        (r for r in with_ep if not r.failed),
        key=lambda r: (r.values.get(run.score_key) is None, r.values.get(run.score_key) or 0.0),
    )
    if limit is None:
        return failed + scored[:DEFAULT_LOWEST]
    return (failed + scored)[: max(limit, 0)]


def attach_pictures(
    runs: Sequence[Run],
    out: Path,
    animate: Animator | str | None,
    limit: int | None,
    dataset: Path | None = None,
) -> list[str]:
    """Animate the chosen episodes of each run into ``out/episodes/<run>/<safe id>.gif`` (kept
    where newer than its episode file) and set each row's ``picture`` to any picture found there.
    ``animate``: ``"default"`` for :func:`default_animator` (imported only if there is an episode
    to draw). Returns one warning line per animation that failed (the report goes on without it)."""
    warnings: list[str] = []
    for run in runs:
        folder = out / EPISODE_FOLDER / run.slug
        for row in choose_animated(run, limit) if animate is not None else []:
            assert row.episode is not None
            target = folder / f"{safe_name(row.id)}.gif"
            if target.is_file() and target.stat().st_mtime >= row.episode.stat().st_mtime:
                continue
            if animate == "default":
                animate = default_animator()
            if not callable(animate):
                break
            folder.mkdir(parents=True, exist_ok=True)
            try:
                made = animate(row.episode, target, dataset=dataset)
            except Exception as e:  # one bad episode must not lose the report
                warnings.append(f"{run.label}: {row.id}: animation failed: {type(e).__name__}: {e}")
                continue
            made = Path(made) if made else target
            if made.is_file() and made.resolve().parent != folder.resolve():
                shutil.copyfile(made, folder / made.name)
        if folder.is_dir():
            for row in run.rows:
                for suffix in PICTURE_SUFFIXES:
                    if (folder / f"{safe_name(row.id)}{suffix}").is_file():
                        row.picture = f"{EPISODE_FOLDER}/{run.slug}/{safe_name(row.id)}{suffix}"
                        break
    return warnings


# -- formatting ------------------------------------------------------------------------------------

esc = html.escape


def label_of(key: str) -> str:
    return LABELS.get(key, key.replace("_", " "))


def fmt(v: float | None) -> str:
    return "—" if v is None else f"{v:.3f}"


def _dv(v: float | None) -> str:
    return "" if v is None else repr(float(v))


def _unit_bar(key: str, v: float | None) -> bool:
    return v is not None and key not in LOWER_BETTER and 0.0 <= v <= 1.0


def _value_cell(key: str, v: float | None, best: bool = False, sub: str = "") -> str:
    cls = []
    style = ""
    if _unit_bar(key, v):
        cls.append("bar")
        style = f' style="--f:{v:.4f}"'
    if best:
        cls.append("best")
    c = f' class="{" ".join(cls)}"' if cls else ""
    return f'<td{c}{style} data-v="{_dv(v)}">{fmt(v)}{sub}</td>'


def _best(key: str, values: list[float | None]) -> set[int]:
    have = [(i, v) for i, v in enumerate(values) if v is not None]
    if len(have) < 2 or len({v for _, v in have}) < 2:
        return set()
    target = (min if key in LOWER_BETTER else max)(v for _, v in have)
    return {i for i, v in have if abs(v - target) < 1e-12}


def _run_header(run: Run, sortable: bool = False) -> str:
    s = " data-sortable" if sortable else ""
    return (
        f'<th class="run" data-run="{esc(run.slug)}"{s} title="{esc(str(run.path))}">'
        f'<span class="dot" style="--c:{run.color}"></span>{esc(run.planner)}'
        f'<br><span class="mode">{esc(run.mode)}</span></th>'
    )


def _metric_keys(runs: Sequence[Run]) -> list[str]:
    """Every metric of any run: closed loop's (score first), then open loop's."""
    keys: list[str] = []
    for kind in ("closed", "open"):
        for r in runs:
            if r.kind == kind:
                keys += [k for k in r.keys if k not in keys]
    return keys


# -- sections --------------------------------------------------------------------------------------


def _summary_section(runs: Sequence[Run]) -> str:
    head = "<tr><th class='text'>metric</th>" + "".join(_run_header(r) for r in runs) + "</tr>"
    body = []
    counts = (
        ("scenarios", [r.scenarios for r in runs]),
        ("scored", [r.scored for r in runs]),
        ("failed", [sum(row.failed for row in r.rows) if r.rows else r.scenarios - r.scored for r in runs]),
    )
    for name, vals in counts:
        cells = "".join(
            f'<td data-v="{v}"{" class=nfail" if name == "failed" and v else ""}>{v}</td>' for v in vals
        )
        body.append(f'<tr class="count" data-key="{name}"><th>{name}</th>{cells}</tr>')
    kinds = {r.kind for r in runs}
    for kind, title in (("closed", "closed loop (nuPlan CLS)"), ("open", "open loop")):
        if kind not in kinds:
            continue
        keys = _metric_keys([r for r in runs if r.kind == kind])
        body.append(f'<tr class="group"><th colspan="{len(runs) + 1}">{title}</th></tr>')
        for k in keys:
            vals = [r.summary.get(k) if r.kind == kind else None for r in runs]
            best = _best(k, vals)
            cls = "score-row" if k in ("score", "ols") else "metric"
            cells = "".join(_value_cell(k, v, i in best) for i, v in enumerate(vals))
            name = f'<th title="{esc(k)}">{esc(label_of(k))}</th>'
            body.append(f'<tr class="{cls}" data-key="{esc(k)}">{name}{cells}</tr>')
    return (
        '<section id="summary"><h2>Summary</h2>'
        '<p class="note">Means over all scenarios of each file; a failed scenario counts as 0 in the '
        "closed-loop score and metrics (and as a miss with OLS 0 in open loop). "
        "Bold: the best of the row.</p>"
        f'<div class="wrap"><table id="summary-table"><thead>{head}</thead><tbody>{"".join(body)}</tbody>'
        "</table></div></section>"
    )


def _types_section(runs: Sequence[Run]) -> str:
    types = sorted({t for r in runs for t in r.by_type})
    if not types:
        return (
            '<section id="types"><h2>By scenario type</h2>'
            '<p class="note">No by_type in the results.</p></section>'
        )
    keys = _metric_keys(runs)
    options = "".join(f'<option value="{esc(k)}">{esc(label_of(k))}</option>' for k in keys)
    head = (
        '<tr><th class="text" data-sortable>scenario type</th><th data-sortable>scenarios</th>'
        + "".join(_run_header(r, sortable=True) for r in runs)
        + "</tr>"
    )
    bodies = []
    for j, k in enumerate(keys):
        trs = []
        for i, t in enumerate(types):
            ns = [r.by_type[t]["scenarios"] for r in runs if t in r.by_type]
            n = max((x for x in ns if isinstance(x, int)), default=None)
            vals = [r.by_type[t]["values"].get(k) if t in r.by_type else None for r in runs]
            best = _best(k, vals)
            cells = []
            for ri, (r, v) in enumerate(zip(runs, vals)):
                rn = r.by_type[t]["scenarios"] if t in r.by_type else None
                sub = f' <span class="mode">n={rn}</span>' if rn is not None and rn != n else ""
                cells.append(_value_cell(k, v, ri in best, sub))
            trs.append(
                f'<tr data-i="{i}"><th class="text" data-v="{esc(t)}" data-type="text">'
                f'<a href="#scenarios" data-filter="{esc(t)}" title="show these scenarios">{esc(t)}</a></th>'
                f'<td data-v="{"" if n is None else n}">{"" if n is None else n}</td>{"".join(cells)}</tr>'
            )
        hidden = "" if j == 0 else " hidden"
        bodies.append(f'<tbody data-metric="{esc(k)}"{hidden}>{"".join(trs)}</tbody>')
    return (
        '<section id="types"><h2>By scenario type</h2>'
        '<p class="note">A scenario counts under each of its types. Click a header to sort, a type to '
        'list its scenarios. <label>Metric: <select id="type-metric">'
        f"{options}</select></label></p>"
        f'<div class="wrap"><table id="type-table"><thead>{head}</thead>{"".join(bodies)}</table></div>'
        "</section>"
    )


def _scenario_section(runs: Sequence[Run]) -> tuple[str, list[dict[str, Any]]]:
    keys = _metric_keys(runs)
    multi = len(runs) > 1
    head = (
        ('<th class="text" data-sortable>run</th>' if multi else "")
        + '<th class="text" data-sortable>scenario</th><th class="text" data-sortable>status</th>'
        + '<th class="text" data-sortable>types</th>'
        + "".join(f'<th data-sortable title="{esc(k)}">{esc(label_of(k))}</th>' for k in keys)
    )
    trs = []
    data_rows: list[dict[str, Any]] = []
    for ri, run in enumerate(runs):
        for row in run.rows:
            i = len(data_rows)
            search = " ".join([row.id, *row.types]).lower()
            cells = []
            if multi:
                mode = f'<br><span class="mode">{esc(run.mode)}</span>' if run.mode else ""
                cells.append(
                    f'<td class="text runcell" data-v="{ri:03d}" title="{esc(run.label)}">'
                    f'<span class="dot" style="--c:{run.color}"></span>{esc(run.planner)}{mode}</td>'
                )
            link = f' <a class="anim" href="{esc(row.picture)}">animation</a>' if row.picture else ""
            err = f'<div class="err">{esc(row.error or "")}</div>' if row.failed else ""
            cells.append(
                f'<td class="id" data-v="{esc(row.id)}" data-type="text">{esc(row.id)}{link}{err}</td>'
            )
            badge = (
                '<span class="badge failed">FAILED</span>'
                if row.failed
                else '<span class="badge ok">ok</span>'
            )
            cells.append(
                f'<td class="status" data-v="{0 if row.failed else 1}" data-type="text">{badge}</td>'
            )
            chips = "".join(
                f'<span class="chip" data-filter="{esc(t)}">{esc(t).replace("_", "_<wbr>")}</span>'
                for t in row.types
            )
            cells.append(
                f'<td class="types" data-v="{esc(" ".join(row.types))}" data-type="text">{chips}</td>'
            )
            for k in keys:
                v = row.values.get(k)
                if row.failed and k == run.score_key:
                    cells.append('<td class="zero" data-v="-1">failed</td>')
                    continue
                cls, style = "", ""
                if v is not None and k == run.score_key and _unit_bar(k, v):
                    cls = ' class="bar score zero"' if v == 0 else ' class="bar score"'
                    style = f' style="--f:{v:.4f}"'
                elif v is not None and k not in LOWER_BETTER:
                    cls = ' class="zero"' if v == 0 else ' class="part"' if v < 1 else ' class="one"'
                elif v is not None and k == "miss_rate":
                    cls = ' class="zero"' if v > 0 else ' class="one"'
                cells.append(f'<td{cls}{style} data-v="{_dv(v)}">{fmt(v)}</td>')
            cls = "srow failed" if row.failed else "srow"
            trs.append(
                f'<tr class="{cls}" data-i="{i}" data-run="{esc(run.slug)}" data-id="{esc(row.id)}" '
                f'data-search="{esc(search)}">{"".join(cells)}</tr>'
            )
            data_rows.append(
                {
                    "run": ri,
                    "id": row.id,
                    "score": row.values.get(run.score_key),
                    "error": row.error,
                    "anim": row.picture,
                    "info": row.info,
                }
            )
    missing = [r.label for r in runs if not r.has_per_scenario]
    note = (
        f" No per-scenario entries in: {esc(', '.join(missing))} (only their failures are listed)."
        if missing
        else ""
    )
    run_options = "".join(f'<option value="{esc(r.slug)}">{esc(r.label)}</option>' for r in runs)
    n_failed = sum(r.failed for run in runs for r in run.rows)
    section = (
        '<section id="scenarios"><h2>Scenarios</h2>'
        '<p class="note">One row per run and scenario. Click a header to sort, a row for its details '
        f"(error, measurements, the scenario in the other runs, its animation), a type to filter by it. "
        f"{n_failed} failed.{note}</p>"
        '<div class="controls"><input id="filter" type="search" placeholder="filter: id or type substring" '
        'aria-label="filter by id or type">'
        f'<label>run <select id="run-filter"><option value="">all runs</option>{run_options}</select></label>'
        '<label><input id="only-failed" type="checkbox"> only failed</label>'
        '<span id="shown-count"></span></div>'
        f'<div class="wrap scroll"><table id="scenario-table"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(trs)}</tbody></table></div></section>"
    )
    return section, data_rows


# -- plots (hand-built SVG) -------------------------------------------------------------------------


def _svg(width: int, height: int, body: list[str], label: str) -> str:
    return (
        f'<svg viewBox="0 0 {width} {height}" width="{width}" height="{height}" role="img" '
        f'aria-label="{esc(label)}">{"".join(body)}</svg>'
    )


def _text(x: float, y: float, s: str, size: int = 11, anchor: str = "start", weight: str = "normal") -> str:
    return (
        f'<text x="{x:.1f}" y="{y:.1f}" font-size="{size}" text-anchor="{anchor}" '
        f'font-weight="{weight}">{esc(s)}</text>'
    )


def histogram_svg(runs: Sequence[Run], bins: int = 10) -> str:
    """Small multiples: per run, the histogram of its per-scenario scores on [0, 1] (a red bar for
    the failed ones), one shared count axis."""
    panels = [r for r in runs if r.rows]
    if not panels:
        return ""
    counts = []
    for r in panels:
        c = [0] * bins
        for row in r.rows:
            v = row.values.get(r.score_key)
            if not row.failed and v is not None:
                c[min(max(int(v * bins), 0), bins - 1)] += 1
        counts.append((c, sum(row.failed for row in r.rows)))
    top = max(1, *(max(*c, f) for c, f in counts))
    cols = min(4, len(panels))
    pw, ph = 300, 190
    left, right, ptop, bottom = 34, 10, 34, 28
    body = []
    for k, (r, (c, nfail)) in enumerate(zip(panels, counts)):
        ox, oy = (k % cols) * pw, (k // cols) * ph
        x0, x1, y0, y1 = ox + left, ox + pw - right, oy + ptop, oy + ph - bottom
        fail_w = 14
        hx0 = x0 + fail_w + 12
        bw = (x1 - hx0) / bins
        mean = r.summary.get(r.score_key)
        body.append(_text(ox + left, oy + 14, r.label, 12, weight="600"))
        body.append(
            _text(ox + left, oy + 27, f"mean {label_of(r.score_key)} {fmt(mean)}, n={len(r.rows)}", 10)
        )
        for frac in (0.0, 0.5, 1.0):
            y = y1 - (y1 - y0) * frac
            body.append(f'<line class="grid" x1="{x0}" x2="{x1}" y1="{y:.1f}" y2="{y:.1f}"/>')
            body.append(_text(x0 - 4, y + 3.5, f"{round(top * frac)}", 9, "end"))
        for b, n in enumerate(c):
            h = (y1 - y0) * n / top
            x = hx0 + b * bw
            body.append(
                f'<rect x="{x + 0.5:.1f}" y="{y1 - h:.1f}" width="{bw - 1:.1f}" height="{h:.1f}" '
                f'fill="{r.color}">'
                f"<title>{b / bins:.1f}–{(b + 1) / bins:.1f}: {n} scenarios</title></rect>"
            )
        h = (y1 - y0) * nfail / top
        body.append(
            f'<rect x="{x0}" y="{y1 - h:.1f}" width="{fail_w}" height="{h:.1f}" fill="#c0392b">'
            f"<title>failed: {nfail}</title></rect>"
        )
        body.append(f'<line class="axis" x1="{x0}" x2="{x1}" y1="{y1}" y2="{y1}"/>')
        body.append(_text(x0 + fail_w / 2, y1 + 12, "fail", 9, "middle"))
        for frac in (0.0, 0.5, 1.0):
            body.append(_text(hx0 + frac * (x1 - hx0), y1 + 12, f"{frac:g}", 9, "middle"))
    rows_n = math.ceil(len(panels) / cols)
    return _svg(cols * pw, rows_n * ph, body, "histograms of per-scenario scores")


def pass_rates(run: Run) -> dict[str, float]:
    """Per metric not in :data:`CONTINUOUS` (an unknown one: where its per-scenario values are all
    in {0, 0.5, 1}), the share of the run's scenarios with full marks (1; 0 for a lower-is-better
    one such as a miss); a failed scenario does not pass."""
    out: dict[str, float] = {}
    if not run.rows:
        return out
    for k in run.keys:
        if k == run.score_key:
            continue
        vals = [row.values.get(k) for row in run.rows if not row.failed]
        have = [v for v in vals if v is not None]
        if not have or k in CONTINUOUS or (k not in LABELS and any(v not in (0.0, 0.5, 1.0) for v in have)):
            continue
        good = 0.0 if k in LOWER_BETTER else 1.0
        out[k] = sum(v == good for v in have) / len(run.rows)
    return out


def pass_rate_svg(runs: Sequence[Run]) -> str:
    """Grouped horizontal bars: per pass/fail metric, one bar per run (its pass rate)."""
    rates = [pass_rates(r) for r in runs]
    keys = [k for k in _metric_keys(runs) if any(k in p for p in rates)]
    if not keys:
        return ""
    bar, gap, label_w, plot_w = 11, 12, 190, 520
    legend_h = 22 * math.ceil(len(runs) / 4) + 8
    group_h = len(runs) * bar + gap
    height = legend_h + len(keys) * group_h + 30
    x0, x1 = label_w, label_w + plot_w
    body = []
    for i, r in enumerate(runs):
        lx, ly = (i % 4) * 200, 6 + (i // 4) * 22
        body.append(f'<rect x="{lx}" y="{ly}" width="12" height="12" fill="{r.color}"/>')
        body.append(_text(lx + 17, ly + 10.5, r.label, 11))
    y_end = legend_h + len(keys) * group_h
    for frac in (0, 0.25, 0.5, 0.75, 1.0):
        x = x0 + plot_w * frac
        body.append(f'<line class="grid" x1="{x:.1f}" x2="{x:.1f}" y1="{legend_h - 4}" y2="{y_end}"/>')
        body.append(_text(x, y_end + 14, f"{frac * 100:.0f}%", 10, "middle"))
    for g, k in enumerate(keys):
        gy = legend_h + g * group_h
        body.append(_text(x0 - 8, gy + len(runs) * bar / 2 + 4, label_of(k), 12, "end"))
        for i, (r, p) in enumerate(zip(runs, rates)):
            if k not in p:
                continue
            w = plot_w * p[k]
            y = gy + i * bar
            body.append(
                f'<rect x="{x0}" y="{y + 1}" width="{w:.1f}" height="{bar - 2}" fill="{r.color}">'
                f"<title>{esc(r.label)}: {label_of(k)} {p[k] * 100:.1f}%</title></rect>"
            )
            body.append(_text(x0 + w + 4, y + bar - 2.5, f"{p[k] * 100:.1f}%", 9))
    body.append(f'<line class="axis" x1="{x0}" x2="{x0}" y1="{legend_h - 4}" y2="{y_end}"/>')
    return _svg(x1 + 50, height, body, "pass rates per metric")


def _plots_section(runs: Sequence[Run]) -> str:
    hist = histogram_svg(runs)
    bars = pass_rate_svg(runs)
    parts = ['<section id="plots" class="plots"><h2>Distributions</h2>']
    if hist:
        parts.append(
            '<h3>Per-scenario scores</h3><p class="note">Per run, how many scenarios scored in each '
            "tenth of [0, 1]; the red bar left of 0 counts the failed ones. One count axis for all.</p>"
            + hist
        )
    if bars:
        parts.append(
            '<h3>Pass rates</h3><p class="note">Per pass/fail metric, the share of scenarios that pass '
            "with full marks (1; for a miss, no miss). A failed scenario does not pass. Continuous "
            "scores (ego progress, OLS, displacement errors) are in the tables above.</p>" + bars
        )
    if not hist and not bars:
        parts.append('<p class="note">No per-scenario entries to plot.</p>')
    parts.append("</section>")
    return "".join(parts)


def _runs_section(runs: Sequence[Run]) -> str:
    trs = []
    for r in runs:
        s = r.settings
        share = ", ".join(
            f"{k.removesuffix('_s')} {v * 100:.0f}%" for k, v in (r.extra.get("time_share") or {}).items()
        )
        cells = [
            f'<th class="text"><span class="dot" style="--c:{r.color}"></span>{esc(r.label)}</th>',
            f'<td class="text">{"closed loop" if r.kind == "closed" else "open loop"}</td>',
            f'<td class="text">{esc(str(r.path))}</td>',
            f'<td class="text">{esc(str(s.get("data", "")))}</td>',
            f'<td class="text">{esc(str(s.get("checkpoint") or ""))}</td>',
            f"<td>{esc(str(s.get('max_steps', '')))}</td>",
            f"<td>{esc(str(r.extra.get('wall_s', '')))}</td>",
            f"<td>{esc(str(r.extra.get('steps_per_s', '') or ''))}</td>",
            f'<td class="text">{esc(share)}</td>',
        ]
        trs.append(f"<tr>{''.join(cells)}</tr>")
    head = (
        '<tr><th class="text">run</th><th class="text">kind</th><th class="text">file</th>'
        '<th class="text">dataset</th><th class="text">checkpoint</th><th>max steps</th><th>wall [s]</th>'
        '<th>steps/s</th><th class="text">time share</th></tr>'
    )
    return (
        '<section id="runs"><h2>Runs</h2>'
        f'<div class="wrap"><table id="runs-table"><thead>{head}</thead><tbody>{"".join(trs)}</tbody></table>'
        "</div></section>"
    )


def _asset(name: str) -> str:
    return (resources.files("int2planner.viz") / "report_assets" / name).read_text(encoding="utf-8")


def render_html(runs: Sequence[Run], title: str = "int2planner report") -> str:
    """The whole page for ``runs`` (named, with pictures attached)."""
    scen, data_rows = _scenario_section(runs)
    data = {"runs": [r.label for r in runs], "rows": data_rows}
    blob = json.dumps(data, separators=(",", ":"), default=str).replace("<", "\\u003c")
    try:
        from importlib.metadata import version

        ver = version("int2planner")
    except Exception:
        ver = "?"
    when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    n = sum(len(r.rows) for r in runs)
    return (
        '<!doctype html><html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{esc(title)}</title><style>{_asset('report.css')}</style></head><body>"
        f"<header><h1>{esc(title)}</h1>"
        f'<p class="meta">{len(runs)} result file{"s" if len(runs) != 1 else ""}, {n} scenario rows · '
        f"generated {when} by int2planner {esc(ver)}</p>"
        '<nav><a href="#summary">Summary</a><a href="#types">By scenario type</a>'
        '<a href="#scenarios">Scenarios</a><a href="#plots">Distributions</a><a href="#runs">Runs</a></nav>'
        "</header><main>"
        + _summary_section(runs)
        + _types_section(runs)
        + scen
        + _plots_section(runs)
        + _runs_section(runs)
        + f'</main><script id="report-data" type="application/json">{blob}</script>'
        f"<script>{_asset('report.js')}</script></body></html>"
    )


def build_report(
    results: Sequence[Path],
    out: Path,
    animations: int | None = None,
    animate: Animator | str | None = "default",
    dataset: Path | None = None,
    title: str = "int2planner report",
) -> tuple[Path, list[str]]:
    """Write ``out/index.html`` for the result files ``results``; returns its path and warnings.

    ``animations``: at most this many animated episodes per run (None: the failed ones and the
    :data:`DEFAULT_LOWEST` lowest-scoring; 0: none). ``animate``: the function that draws an
    episode file (``"default"``: :func:`default_animator`; None: none, existing pictures are still
    linked). ``dataset``: passed to it (None: the map saved with each episode).
    """
    if not results:
        raise InputError("report: no result files given")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    runs = [parse_run(p, load_result(p)) for p in results]
    _name_runs(runs)
    out.mkdir(parents=True, exist_ok=True)
    warnings = attach_pictures(runs, out, animate, animations, dataset)
    index = out / "index.html"
    tmp = out / ".index.html.tmp"
    tmp.write_text(render_html(runs, title), encoding="utf-8")
    tmp.replace(index)
    return index, warnings
