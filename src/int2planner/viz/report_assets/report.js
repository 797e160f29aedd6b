// int2planner report: sorting, filtering and row details. Inlined into index.html by
// int2planner.viz.report; plain browser JavaScript, no libraries, no network.
(function () {
  "use strict";

  const DATA = JSON.parse(document.getElementById("report-data").textContent);

  // -- sorting: a click on a header with data-sortable sorts every tbody of its table ----------
  function cellKey(row, idx) {
    const cell = row.cells[idx];
    if (!cell || cell.dataset.v === undefined || cell.dataset.v === "") return null;
    const v = cell.dataset.v;
    const n = Number(v);
    return cell.dataset.type === "text" || Number.isNaN(n) ? v.toLowerCase() : n;
  }

  function sortTable(table, th) {
    const idx = Array.prototype.indexOf.call(th.parentNode.cells, th);
    const asc = th.getAttribute("aria-sort") !== "ascending";
    table.querySelectorAll("thead th").forEach(function (h) { h.removeAttribute("aria-sort"); });
    th.setAttribute("aria-sort", asc ? "ascending" : "descending");
    Array.prototype.forEach.call(table.tBodies, function (tbody) {
      closeDetails(tbody);
      const rows = Array.prototype.filter.call(tbody.rows, function (r) { return !r.classList.contains("detail"); });
      rows.sort(function (a, b) {
        const x = cellKey(a, idx);
        const y = cellKey(b, idx);
        const order = Number(a.dataset.i) - Number(b.dataset.i);
        if (x === null || y === null) {
          if (x === y) return order;
          return x === null ? 1 : -1; // empty cells last, in either direction
        }
        let c = typeof x === "number" && typeof y === "number" ? x - y : String(x).localeCompare(String(y));
        if (!asc) c = -c;
        return c !== 0 ? c : order;
      });
      rows.forEach(function (r) { tbody.appendChild(r); });
    });
  }

  document.querySelectorAll("table").forEach(function (table) {
    table.querySelectorAll("thead th[data-sortable]").forEach(function (th) {
      th.tabIndex = 0;
      th.title = th.title || "sort";
      th.addEventListener("click", function () { sortTable(table, th); });
      th.addEventListener("keydown", function (e) {
        if (e.key === "Enter" || e.key === " ") { e.preventDefault(); sortTable(table, th); }
      });
    });
  });

  // -- per-type table: the metric shown ---------------------------------------------------------
  const typeMetric = document.getElementById("type-metric");
  if (typeMetric) {
    typeMetric.addEventListener("change", function () {
      document.querySelectorAll("#type-table tbody").forEach(function (tb) {
        tb.hidden = tb.dataset.metric !== typeMetric.value;
      });
    });
  }

  // -- per-scenario table: filters ------------------------------------------------------------
  const table = document.getElementById("scenario-table");
  const filter = document.getElementById("filter");
  const runFilter = document.getElementById("run-filter");
  const onlyFailed = document.getElementById("only-failed");
  const shownCount = document.getElementById("shown-count");

  function scenarioRows() {
    return table ? Array.prototype.slice.call(table.querySelectorAll("tbody tr.srow")) : [];
  }

  function applyFilter() {
    const q = filter.value.trim().toLowerCase();
    const run = runFilter.value;
    const failedOnly = onlyFailed.checked;
    const rows = scenarioRows();
    let shown = 0;
    rows.forEach(function (r) {
      const ok = (!q || r.dataset.search.indexOf(q) >= 0) && (!run || r.dataset.run === run) &&
        (!failedOnly || r.classList.contains("failed"));
      r.hidden = !ok;
      const next = r.nextElementSibling;
      if (next && next.classList.contains("detail")) next.hidden = !ok;
      if (ok) shown += 1;
    });
    shownCount.textContent = shown + " of " + rows.length + " scenarios shown";
  }

  function setFilter(text) {
    filter.value = text;
    applyFilter();
    document.getElementById("scenarios").scrollIntoView();
  }

  if (table) {
    filter.addEventListener("input", applyFilter);
    runFilter.addEventListener("change", applyFilter);
    onlyFailed.addEventListener("change", applyFilter);
    applyFilter();
  }
  document.querySelectorAll("[data-filter]").forEach(function (el) {
    el.addEventListener("click", function (e) {
      e.preventDefault();
      e.stopPropagation();
      setFilter(el.dataset.filter);
    });
  });

  // -- per-scenario table: a click on a row opens its details ----------------------------------
  function closeDetails(tbody) {
    tbody.querySelectorAll("tr.detail").forEach(function (d) { d.remove(); });
    tbody.querySelectorAll("tr.open").forEach(function (r) { r.classList.remove("open"); });
  }

  function el(tag, attrs, text) {
    const e = document.createElement(tag);
    Object.keys(attrs || {}).forEach(function (k) { e.setAttribute(k, attrs[k]); });
    if (text !== undefined && text !== null) e.textContent = String(text);
    return e;
  }

  function fmt(v) {
    if (v === null || v === undefined) return "—";
    if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toFixed(3);
    if (typeof v === "object") return JSON.stringify(v);
    return String(v);
  }

  function keyValueTable(title, obj) {
    const box = el("div");
    box.appendChild(el("h4", {}, title));
    const t = el("table");
    Object.keys(obj).forEach(function (k) {
      const tr = el("tr");
      tr.appendChild(el("th", {}, k));
      tr.appendChild(el("td", {}, fmt(obj[k])));
      t.appendChild(tr);
    });
    box.appendChild(t);
    return box;
  }

  function detailFor(row) {
    const info = DATA.rows[Number(row.dataset.i)];
    const td = el("td", { colspan: String(row.cells.length) });
    if (info.error) td.appendChild(el("div", { class: "errbox" }, "failed: " + info.error));
    const grid = el("div", { class: "detail-grid" });
    if (info.anim) {
      const fig = el("div");
      fig.appendChild(el("img", { src: info.anim, alt: "episode of " + info.id, loading: "lazy" }));
      grid.appendChild(fig);
    } else {
      grid.appendChild(el("div", { class: "noanim" },
        "No picture of this episode (simulate --save-episodes records them; the report animates the failed and lowest-scoring ones)."));
    }
    const others = DATA.rows.filter(function (o) { return o.id === info.id; });
    if (others.length > 1) {
      const box = el("div");
      box.appendChild(el("h4", {}, "this scenario in every run"));
      const t = el("table");
      others.forEach(function (o) {
        const tr = el("tr");
        tr.appendChild(el("th", {}, DATA.runs[o.run]));
        tr.appendChild(el("td", {}, o.error ? "failed" : o.score === null ? "—" : o.score.toFixed(3)));
        const a = el("td");
        if (o.anim) a.appendChild(el("a", { href: o.anim, class: "anim" }, "animation"));
        tr.appendChild(a);
        if (o === info) tr.style.fontWeight = "700";
        t.appendChild(tr);
      });
      box.appendChild(t);
      grid.appendChild(box);
    }
    const flat = {};
    Object.keys(info.info || {}).forEach(function (k) {
      const v = info.info[k];
      if (!v || typeof v !== "object") flat[k] = v;
    });
    if (Object.keys(flat).length) grid.appendChild(keyValueTable("episode", flat));
    Object.keys(info.info || {}).forEach(function (k) {
      const v = info.info[k];
      if (v && typeof v === "object") grid.appendChild(keyValueTable(k, v));
    });
    td.appendChild(grid);
    const tr = el("tr", { class: "detail" });
    tr.appendChild(td);
    return tr;
  }

  if (table) {
    table.tBodies[0].addEventListener("click", function (e) {
      if (e.target.closest("a")) return; // links open their file
      const row = e.target.closest("tr.srow");
      if (!row) return;
      const next = row.nextElementSibling;
      if (next && next.classList.contains("detail")) {
        next.remove();
        row.classList.remove("open");
        return;
      }
      row.classList.add("open");
      row.parentNode.insertBefore(detailFor(row), row.nextSibling);
    });
  }
})();
