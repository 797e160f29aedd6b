"""`int2planner report`: the HTML built from result files, bad input -> exit 2, episodes turned into
animations, and the page as headless Chromium shows it (sorting, filtering, failed rows, offline)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from int2planner.cli import main
from int2planner.metrics.closed_loop import MetricName
from int2planner.viz.report import build_report, safe_name

METRICS = tuple(str(m) for m in MetricName)  # the closed-loop metrics, in the result's order
TYPES = {
    "scn-alpha": ["changing_lane"],
    "scn-beta": ["starting_left_turn", "changing_lane"],
    "scn-gamma": ["stopping_with_lead"],
}
REPO = Path(__file__).resolve().parents[1]
REAL = sorted((REPO / "runs" / "cl17").glob("cl_grid_s9_*.json"))


def _closed(planner: str, mode: str, scores: dict[str, float], failed: dict[str, str]) -> dict:
    """A closed-loop result like ``simulate`` writes: failed scenarios count as 0 in the means."""
    per = []
    for sid, score in scores.items():
        m = dict.fromkeys(METRICS, 1.0)
        m["ego_progress"] = score
        m["ego_is_comfortable"] = 0.0 if score < 0.5 else 1.0
        per.append(
            {
                "id": sid,
                "types": TYPES[sid],
                "score": score,
                **m,
                "details": {"collisions": 0.0},
                "steps": 150,
            }
        )
    n = len(per) + len(failed)
    by_type = {}
    for t in sorted({t for ts in TYPES.values() for t in ts}):
        ents = [e for e in per if t in e["types"]]
        nt = len(ents) + sum(1 for f in failed if t in TYPES[f])
        by_type[t] = {
            "scenarios": nt,
            "scored": len(ents),
            "score": sum(e["score"] for e in ents) / nt,
            "metrics": {k: sum(e[k] for e in ents) / nt for k in METRICS},
        }
    return {
        "planner": planner,
        "mode": mode,
        "scenarios": n,
        "scored": len(per),
        "score": sum(scores.values()) / n,
        "metrics": {k: sum(e[k] for e in per) / n for k in METRICS},
        "by_type": by_type,
        "per_scenario": per,
        "failed": [{"id": f, "types": TYPES[f], "error": err} for f, err in failed.items()],
        "wall_s": 1.0,
        "steps_per_s": 450.0,
        "time_share": {"sumo_s": 0.5, "planner_s": 0.5},
        "settings": {"data": "/nonexistent/data", "planner": planner, "mode": mode, "max_steps": 150},
    }


TINY_GIF = bytes.fromhex(
    "47494638396101000100800000000000ffffff21f90401000000002c00000000010001000002024401003b"
)
ERROR = "planner: step 121: took 1.01 s, over the budget of 1.00 s"


def _write_pair(folder: Path) -> list[Path]:
    a = _closed("alpha_planner", "nonreactive", {"scn-alpha": 1.0, "scn-beta": 0.5}, {"scn-gamma": ERROR})
    b = _closed("beta_planner", "reactive", {"scn-alpha": 0.2, "scn-beta": 0.9, "scn-gamma": 0.6}, {})
    paths = [folder / "a.json", folder / "b.json"]
    for p, r in zip(paths, (a, b)):
        p.write_text(json.dumps(r))
    return paths


def _open_loop(per_scenario: bool) -> dict:
    r = {
        "planner": "constant_velocity",
        "scenarios": 2,
        "scored": 1,
        "plan_ade": 1.5,
        "plan_fde": 3.0,
        "pred_minade6": None,
        "pred_minfde6": None,
        "miss_rate": 1.0,
        "ols": 0.25,
        "by_type": {"changing_lane": {"scenarios": 2, "scored": 1, "plan_ade": 1.5, "ols": 0.25}},
        "failed": [{"id": "ol-2", "types": ["changing_lane"], "error": "planner raised ValueError: boom"}],
    }
    if per_scenario:
        r["per_scenario"] = [
            {
                "id": "ol-1",
                "types": ["changing_lane"],
                "plan_ade": 1.5,
                "plan_fde": 3.0,
                "miss": True,
                "ols": 0.5,
            }
        ]
    return r


# -- without a browser ------------------------------------------------------------------------------


def test_report_cli_writes_offline_page(tmp_path, capsys):
    paths = _write_pair(tmp_path)
    out = tmp_path / "rep"
    assert main(["report", *map(str, paths), "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    page = (out / "index.html").read_text()
    assert "http://" not in page and "https://" not in page and 'src="//' not in page
    for sid in TYPES:
        assert sid in page
    assert ERROR in page and "FAILED" in page
    assert page.count("<svg") == 2  # histograms and pass rates, inline


@pytest.mark.parametrize(
    "content, what",
    [
        (None, "no such result file"),
        ("{not json", "not JSON"),
        ("[1, 2]", "not a result"),
        ('{"planner": "x", "by_type": {}}', "not a result"),
        ('{"planner": "x", "score": 1, "metrics": {}, "per_scenario": {}}', "'per_scenario' is not a list"),
        ('{"planner": "x", "ols": 1, "failed": [{"error": "e"}]}', "failed[0]"),
    ],
)
def test_report_bad_input_exits_2(tmp_path, capsys, content, what):
    p = tmp_path / "r.json"
    if content is not None:
        p.write_text(content)
    assert main(["report", str(p), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and str(p) in err and what in err and "\n" not in err


def test_report_bad_flags_exit_2(tmp_path, capsys):
    (p,) = _write_pair(tmp_path)[:1]
    assert main(["report", str(p), "--out", str(tmp_path / "rep"), "--animations", "-1"]) == 2
    (tmp_path / "file").write_text("")
    assert main(["report", str(p), "--out", str(tmp_path / "file")]) == 2
    assert main(["report", "--out", str(tmp_path / "rep")]) == 2  # no result file


@pytest.mark.parametrize("per_scenario", [True, False])
def test_report_open_loop(tmp_path, per_scenario):
    p = tmp_path / "ol.json"
    p.write_text(json.dumps(_open_loop(per_scenario)))
    index, _ = build_report([p, *_write_pair(tmp_path)], tmp_path / "rep")
    page = index.read_text()
    assert "OLS" in page and "plan ADE [m]" in page and "open loop" in page
    assert "ol-2" in page and "boom" in page
    assert ("ol-1" in page) == per_scenario


def _with_episodes(folder: Path) -> list[Path]:
    """The pair, with an ``episodes`` mapping (relative paths) in the first and
    ``settings.episodes_dir`` in the second."""
    a, b = _write_pair(folder)
    (folder / "ep_a").mkdir()
    (folder / "ep_b").mkdir()
    ra, rb = json.loads(a.read_text()), json.loads(b.read_text())
    ra["episodes"] = {}
    for sid in ("scn-alpha", "scn-beta"):
        (folder / "ep_a" / f"{sid}.npz").write_bytes(b"episode")
        ra["episodes"][sid] = f"ep_a/{sid}.npz"
    for sid in TYPES:
        (folder / "ep_b" / f"{sid}.npz").write_bytes(b"episode")
    rb["settings"]["episodes_dir"] = "ep_b"
    a.write_text(json.dumps(ra))
    b.write_text(json.dumps(rb))
    return [a, b]


def test_report_animates_episodes(tmp_path):
    paths = _with_episodes(tmp_path)
    calls: list[tuple[Path, Path]] = []

    def animate(episode: Path, out: Path, dataset: Path | None = None) -> Path:
        calls.append((episode, out))
        out.write_bytes(b"GIF89a")
        return out

    out = tmp_path / "rep"
    index, warnings = build_report(paths, out, animations=None, animate=animate)
    assert warnings == []
    # default: every failed one (none has an episode) and the 3 lowest-scoring of each run
    assert sorted(e.name for e, _ in calls) == sorted(
        ["scn-alpha.npz", "scn-beta.npz", *[f"{s}.npz" for s in TYPES]]
    )
    page = index.read_text()
    for _, gif in calls:
        rel = gif.relative_to(out).as_posix()
        assert rel.startswith("episodes/") and f'href="{rel}"' in page
    build_report(paths, out, animate=animate)  # up to date: drawn again only if the episode is newer
    assert len(calls) == 5

    calls.clear()
    build_report(paths, tmp_path / "rep1", animations=1, animate=animate)
    assert [(e.parent.name, e.name) for e, _ in calls] == [
        ("ep_a", "scn-beta.npz"),
        ("ep_b", "scn-alpha.npz"),
    ]
    calls.clear()
    build_report(paths, tmp_path / "rep0", animations=0, animate=animate)
    assert calls == []


def test_report_animation_failure_is_a_warning(tmp_path):
    def animate(episode: Path, out: Path, dataset: Path | None = None) -> Path:
        raise RuntimeError("no map")

    index, warnings = build_report(_with_episodes(tmp_path), tmp_path / "rep", animate=animate)
    assert len(warnings) == 5 and all("no map" in w for w in warnings)
    assert index.is_file() and "animation</a>" not in index.read_text()


def test_report_links_existing_pictures(tmp_path):
    paths = _write_pair(tmp_path)
    out = tmp_path / "rep"
    index, _ = build_report(paths, out, animate=None)
    assert "animation</a>" not in index.read_text()
    folder = out / "episodes" / "alpha_planner_nonreactive"
    folder.mkdir(parents=True)
    (folder / f"{safe_name('scn-gamma')}.gif").write_bytes(b"GIF89a")
    index, _ = build_report(paths, out, animate=None)
    assert 'href="episodes/alpha_planner_nonreactive/scn-gamma.gif"' in index.read_text()


def test_safe_name():
    assert safe_name("grid-s9-r000_car_137_00320") == "grid-s9-r000_car_137_00320"
    a, b = safe_name("a/b"), safe_name("a:b")
    assert a != b and "/" not in a and ":" not in b


# -- in headless Chromium ---------------------------------------------------------------------------

CHROMIUM = os.environ.get("INT2PLANNER_CHROMIUM") or "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    """A headless Chromium (Debian's, through playwright), with a fresh profile."""
    if not (Path(CHROMIUM).is_file() and os.access(CHROMIUM, os.X_OK)) and not shutil.which("chromium"):
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install --no-install-recommends chromium)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (dev extra)")
    exe = CHROMIUM if Path(CHROMIUM).is_file() else shutil.which("chromium")
    with sync_api.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")),
            executable_path=exe,
            headless=True,
            args=CHROMIUM_ARGS,
            viewport={"width": 1400, "height": 900},
        )
        try:
            yield ctx
        finally:
            ctx.close()


class Page:
    """A loaded report page, with its console errors and every request it made."""

    def __init__(self, ctx, index: Path):
        self.errors: list[str] = []
        self.requests: list[str] = []
        self.page = ctx.new_page()
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.goto(index.resolve().as_uri())
        self.page.wait_for_load_state("load")

    def visible_rows(self) -> list[tuple[str, str]]:
        rows = self.page.eval_on_selector_all(
            "#scenario-table tbody tr.srow",
            "rows => rows.filter(r => !r.hidden).map(r => [r.dataset.run, r.dataset.id])",
        )
        return [tuple(r) for r in rows]

    def shown(self) -> str:
        return self.page.inner_text("#shown-count")

    def close(self):
        self.page.close()
        assert self.errors == [], self.errors
        assert self.requests and all(u.startswith("file://") for u in self.requests), self.requests


def test_report_in_chromium(browser, tmp_path):
    index, _ = build_report(_write_pair(tmp_path), tmp_path / "rep")
    assert "http://" not in index.read_text() and "https://" not in index.read_text()
    pg = Page(browser, index)
    p = pg.page

    def summary(key: str) -> list[str]:
        return p.eval_on_selector_all(
            f'#summary-table tr[data-key="{key}"] td', "tds => tds.map(td => td.textContent.trim())"
        )

    assert summary("score") == ["0.500", "0.567"]  # (1 + 0.5 + 0) / 3 and (0.2 + 0.9 + 0.6) / 3
    assert summary("ego_is_comfortable") == [f"{2 / 3:.3f}", f"{2 / 3:.3f}"]
    assert summary("failed") == ["1", "0"] and summary("scenarios") == ["3", "3"]
    heads = p.eval_on_selector_all("#summary-table thead th.run", "ths => ths.map(t => t.innerText)")
    assert [h.split()[0] for h in heads] == ["alpha_planner", "beta_planner"]

    a, b = "alpha_planner_nonreactive", "beta_planner_reactive"
    assert pg.visible_rows() == [(r, sid) for r in (a, b) for sid in TYPES]
    assert pg.shown() == "6 of 6 scenarios shown"

    # the failed scenario: marked, with its error
    failed = p.locator("#scenario-table tr.srow.failed")
    assert failed.count() == 1
    assert failed.get_attribute("data-id") == "scn-gamma" and failed.get_attribute("data-run") == a
    assert "FAILED" in failed.inner_text() and ERROR in failed.inner_text()

    # sorting: a click on the score header (ascending, failed first), again (descending)
    score_head = p.locator("#scenario-table thead th", has_text="score")
    score_head.click()
    assert score_head.get_attribute("aria-sort") == "ascending"
    order = [
        (a, "scn-gamma"),
        (b, "scn-alpha"),
        (a, "scn-beta"),
        (b, "scn-gamma"),
        (b, "scn-beta"),
        (a, "scn-alpha"),
    ]
    assert pg.visible_rows() == order
    score_head.click()
    assert pg.visible_rows() == order[::-1]
    p.locator("#scenario-table thead th", has_text="scenario").first.click()
    assert [sid for _, sid in pg.visible_rows()] == ["scn-alpha"] * 2 + ["scn-beta"] * 2 + ["scn-gamma"] * 2

    # filtering: by a type substring, an id substring, the run, only failed
    p.fill("#filter", "left_turn")
    assert pg.visible_rows() == [(a, "scn-beta"), (b, "scn-beta")] and pg.shown() == "2 of 6 scenarios shown"
    p.fill("#filter", "CHANGING")
    assert len(pg.visible_rows()) == 4
    p.fill("#filter", "gam")
    assert len(pg.visible_rows()) == 2
    p.select_option("#run-filter", b)
    assert pg.visible_rows() == [(b, "scn-gamma")]
    p.select_option("#run-filter", "")
    p.fill("#filter", "")
    p.check("#only-failed")
    assert pg.visible_rows() == [(a, "scn-gamma")] and pg.shown() == "1 of 6 scenarios shown"
    p.uncheck("#only-failed")
    assert len(pg.visible_rows()) == 6

    # a click on the failed row opens its details: the error, the scenario in the other run
    failed.click()
    detail = p.locator("#scenario-table tr.detail")
    assert detail.count() == 1
    text = detail.inner_text()
    assert ERROR in text and "this scenario in every run" in text and "0.600" in text
    failed.click()
    assert detail.count() == 0

    # a type in the per-type table filters the scenarios by it; the metric select switches tables
    p.click('#type-table a[data-filter="stopping_with_lead"]')
    assert p.input_value("#filter") == "stopping_with_lead" and len(pg.visible_rows()) == 2
    p.select_option("#type-metric", "ego_is_comfortable")
    visible = p.eval_on_selector_all(
        "#type-table tbody", "bs => bs.filter(b => !b.hidden).map(b => b.dataset.metric)"
    )
    assert visible == ["ego_is_comfortable"]
    pg.close()


def test_report_animation_shown_in_chromium(browser, tmp_path):
    def animate(episode: Path, out: Path, dataset: Path | None = None) -> Path:
        out.write_bytes(TINY_GIF)
        return out

    index, _ = build_report(_with_episodes(tmp_path), tmp_path / "rep", animate=animate)
    pg = Page(browser, index)
    row = pg.page.locator('#scenario-table tr.srow[data-run="alpha_planner_nonreactive"][data-id="scn-beta"]')
    assert row.locator("a.anim").get_attribute("href") == "episodes/alpha_planner_nonreactive/scn-beta.gif"
    row.click()
    img = pg.page.locator("#scenario-table tr.detail img")
    assert img.get_attribute("src") == "episodes/alpha_planner_nonreactive/scn-beta.gif"
    img.wait_for(state="visible")
    assert pg.page.evaluate("() => document.querySelector('tr.detail img').naturalWidth") == 1
    pg.close()


@pytest.mark.skipif(len(REAL) < 2, reason="no closed-loop results in runs/cl17/")
def test_report_real_results_in_chromium(browser, tmp_path):
    index, _ = build_report(REAL[:2], tmp_path / "rep")
    results = [json.loads(p.read_text()) for p in REAL[:2]]
    pg = Page(browser, index)
    cells = pg.page.eval_on_selector_all(
        '#summary-table tr[data-key="score"] td', "tds => tds.map(td => td.textContent.trim())"
    )
    assert cells == [f"{r['score']:.3f}" for r in results]
    n = sum(len(r["per_scenario"]) + len(r["failed"]) for r in results)
    assert pg.shown() == f"{n} of {n} scenarios shown"
    pg.close()
