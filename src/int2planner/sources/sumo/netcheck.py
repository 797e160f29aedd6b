"""Validation of a user's SUMO network file before SUMO (or sumolib) ever reads it.

SUMO and its tools react to a broken network with a crash, a wall of text or, worse, a dataset
with NaN lanes. :func:`check_network` streams the file once through expat (gzip'd or not) and
raises :class:`InputError` with one line naming the file and the first problem: not gzip data,
not UTF-8, not XML, truncated, another SUMO file (routes, additional, config...), no edges /
lanes / junctions, a lane shape that is not a list of finite ``x,y[,z]`` points, a non-positive
length, speed or width, coordinates beyond ±1e8 m, duplicate ids, references to undefined
edges, lanes or junctions, unknown vehicle classes, no lane vehicles may drive on, or no car
route long enough for the demand (``randomTrips --min-distance``).
"""

from __future__ import annotations

import codecs
import gzip
import math
import re
import zlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO
from xml.parsers import expat

from int2planner.errors import InputError

MAX_COORD_M = 1e8
MAX_XML_BYTES = 2 << 30  # decompressed; a gzip bomb stops here
CHUNK = 1 << 20
CAR_CLASS = "passenger"
_TRUNCATED = {
    expat.errors.codes[c]
    for c in (
        expat.errors.XML_ERROR_NO_ELEMENTS,
        expat.errors.XML_ERROR_UNCLOSED_TOKEN,
        expat.errors.XML_ERROR_PARTIAL_CHAR,
        expat.errors.XML_ERROR_UNCLOSED_CDATA_SECTION,
    )
}
_OTHER_ROOTS = {
    "routes": "a SUMO routes or trips file",
    "additional": "a SUMO additional file",
    "configuration": "a SUMO configuration file",
    "sumoConfiguration": "a SUMO configuration file",
    "netconvertConfiguration": "a netconvert configuration file",
    "netgenerateConfiguration": "a netgenerate configuration file",
    "nodes": "a plain-XML nodes file; build a network with netconvert",
    "edges": "a plain-XML edges file; build a network with netconvert",
    "osm": "an OpenStreetMap file; convert it with netconvert",
    "html": "an HTML page",
}
_ENCODING = re.compile(rb"""^<\?xml[^>]*encoding\s*=\s*["']([A-Za-z0-9._-]+)["']""")


def _vehicle_classes() -> frozenset[str]:
    from sumolib.net.lane import SUMO_VEHICLE_CLASSES

    return frozenset(SUMO_VEHICLE_CLASSES)


@dataclass
class _Edge:
    function: str
    start: str | None
    end: str | None
    line: int
    lanes: list[str] = field(default_factory=list)


@dataclass
class _Lane:
    edge: str
    car: bool


class _BadNetworkError(Exception):
    """A problem found in the file (turned into one InputError line); ``malformed``: a broken
    network rather than another kind of file or a network that cannot be used."""

    def __init__(self, message: str, malformed: bool = True):
        super().__init__(message)
        self.malformed = malformed


@dataclass
class _Scan:
    """What the expat pass keeps: ids, permissions, connections and junction positions."""

    classes: frozenset[str]
    stack: list[str] = field(default_factory=list)
    root: str | None = None
    edges: dict[str, _Edge] = field(default_factory=dict)
    lanes: dict[str, _Lane] = field(default_factory=dict)
    junctions: dict[str, tuple[float, float]] = field(default_factory=dict)
    connections: list[tuple[str, str, str, str, str | None, int]] = field(default_factory=list)
    line: Callable[[], int] = lambda: 0

    def start(self, name: str, attrs: dict[str, str]) -> None:
        depth = len(self.stack)
        self.stack.append(name)
        if depth == 0:
            self.root = name
            if name != "net":
                what = _OTHER_ROOTS.get(name)
                what = f" ({what})" if what else ""
                raise _BadNetworkError(f"not a SUMO network: root element <{name}>{what}", False)
        elif depth == 1 and name == "edge":
            self._edge(attrs)
        elif depth == 2 and name == "lane" and self.stack[1] == "edge":
            self._lane(attrs)
        elif depth == 1 and name == "junction":
            self._junction(attrs)
        elif depth == 1 and name == "connection":
            self._connection(attrs)
        elif depth == 1 and name == "location":
            for key in ("netOffset", "convBoundary"):
                if key in attrs:
                    for v in attrs[key].split(","):
                        _number(v, f"<location> {key}", coordinate=True)

    def end(self, name: str) -> None:
        self.stack.pop()
        if len(self.stack) == 1 and name == "edge":
            eid, edge = next(reversed(self.edges.items()))
            if not edge.lanes:
                raise _BadNetworkError(f"edge {eid!r} has no lanes")

    def _edge(self, attrs: dict[str, str]) -> None:
        eid = _need(attrs, "id", "an <edge>")
        if eid in self.edges:
            raise _BadNetworkError(f"duplicate edge id {eid!r}")
        function = attrs.get("function", "normal")
        start, end = attrs.get("from"), attrs.get("to")
        if function == "normal" and (not start or not end):
            raise _BadNetworkError(f"edge {eid!r}: no from/to junction")
        self.edges[eid] = _Edge(function, start, end, self.line())

    def _lane(self, attrs: dict[str, str]) -> None:
        eid = next(reversed(self.edges))
        lid = _need(attrs, "id", f"a <lane> of edge {eid!r}")
        what = f"lane {lid!r}"
        if lid in self.lanes:
            raise _BadNetworkError(f"duplicate lane id {lid!r}")
        index = attrs.get("index", "")
        if not index.isdigit():
            raise _BadNetworkError(f"{what}: index {index!r} is not a lane number")
        length = _number(_need(attrs, "length", what), f"{what} length")
        if length <= 0:
            raise _BadNetworkError(f"{what}: length {length:g}, expected > 0 (a zero-length lane)")
        speed = _number(_need(attrs, "speed", what), f"{what} speed")
        if speed <= 0:
            raise _BadNetworkError(f"{what}: speed {speed:g}, expected > 0")
        if "width" in attrs and _number(attrs["width"], f"{what} width") <= 0:
            raise _BadNetworkError(f"{what}: width {attrs['width']}, expected > 0")
        _shape(_need(attrs, "shape", what), f"{what} shape", self.edges[eid].function != "internal")
        allowed = self._allowed(attrs, what)
        self.lanes[lid] = _Lane(eid, CAR_CLASS in allowed)
        self.edges[eid].lanes.append(lid)

    def _allowed(self, attrs: dict[str, str], what: str) -> set[str]:
        """The lane's vehicle classes, as SUMO reads ``allow`` / ``disallow``."""
        sets = {}
        for key in ("allow", "disallow"):
            if key not in attrs:
                continue
            names = set(attrs[key].split())
            unknown = sorted(names - self.classes - {"all"})
            if unknown:
                raise _BadNetworkError(f"{what} {key}: unknown vehicle class {unknown[0]!r}")
            sets[key] = set(self.classes) if "all" in names else names
        if "allow" in sets:
            return sets["allow"]
        return set(self.classes) - sets.get("disallow", set())

    def _junction(self, attrs: dict[str, str]) -> None:
        jid = _need(attrs, "id", "a <junction>")
        if jid in self.junctions:
            raise _BadNetworkError(f"duplicate junction id {jid!r}")
        what = f"junction {jid!r}"
        x = _number(_need(attrs, "x", what), f"{what} x", coordinate=True)
        y = _number(_need(attrs, "y", what), f"{what} y", coordinate=True)
        if attrs.get("shape"):
            _shape(attrs["shape"], f"{what} shape", False)
        self.junctions[jid] = (x, y)

    def _connection(self, attrs: dict[str, str]) -> None:
        what = "a <connection>"
        start, end = _need(attrs, "from", what), _need(attrs, "to", what)
        lanes = []
        for key in ("fromLane", "toLane"):
            v = _need(attrs, key, what)
            if not v.isdigit():
                raise _BadNetworkError(f"connection {start!r} -> {end!r}: {key} {v!r} is not a lane number")
            lanes.append(v)
        self.connections.append((start, end, lanes[0], lanes[1], attrs.get("via"), self.line()))


def _need(attrs: dict[str, str], key: str, what: str) -> str:
    v = attrs.get(key)
    if v is None or not v.strip():
        raise _BadNetworkError(f"{what} has no {key}")
    return v


def _number(text: str, what: str, coordinate: bool = False) -> float:
    try:
        v = float(text)
    except ValueError:
        raise _BadNetworkError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise _BadNetworkError(f"{what}: {text} is not finite")
    if coordinate and abs(v) > MAX_COORD_M:
        raise _BadNetworkError(f"{what}: {text} is beyond ±{MAX_COORD_M:.0e} m")
    return v


def _shape(text: str, what: str, distinct: bool) -> None:
    """``x,y[,z] x,y[,z] ...``: at least 2 finite points within ±1e8 m (2 distinct ones if
    ``distinct``; SUMO writes internal lanes of 0.1 m whose two points coincide)."""
    points = text.split()
    if len(points) < 2:
        raise _BadNetworkError(f"{what}: {len(points)} point(s), expected at least 2")
    xys = set()
    for k, p in enumerate(points):
        xyz = p.split(",")
        if len(xyz) not in (2, 3):
            raise _BadNetworkError(f"{what}: point {k} {p!r} is not x,y or x,y,z")
        x, y, *_ = (_number(v, f"{what} point {k}", coordinate=True) for v in xyz)
        xys.add((x, y))
    if distinct and len(xys) < 2:
        raise _BadNetworkError(f"{what}: all {len(points)} points coincide (a zero-length lane)")


def _open(path: Path) -> BinaryIO:
    """A binary stream of the XML in ``path`` (gzip is told by its magic number)."""
    try:
        with path.open("rb") as f:
            gzipped = f.read(2) == b"\x1f\x8b"
        if path.name.endswith(".gz") != gzipped:
            what = (
                "gzip data in a file not named .gz (name it .net.xml.gz)"
                if gzipped
                else "named .gz but not gzip data"
            )
            raise _BadNetworkError(what, False)
        return gzip.open(path, "rb") if gzipped else path.open("rb")  # type: ignore[return-value]
    except OSError as e:
        raise _BadNetworkError(f"cannot be read ({e.strerror or e})", False) from None


def check_network(path: Path, min_trip_m: float) -> None:
    """Raise :class:`InputError` unless ``path`` (``.net.xml`` or ``.net.xml.gz``) is a SUMO
    network with drivable lanes and a car route of at least ``min_trip_m`` (module docstring)."""
    try:
        scan = _parse(path)
        _check_structure(scan)
        _check_routable(scan, min_trip_m)
    except _BadNetworkError as e:
        raise InputError(
            f"--network {path}: {'malformed SUMO network: ' if e.malformed else ''}{e}"
        ) from None


def _parse(path: Path) -> _Scan:
    """One streaming expat pass over the file (UTF-8 checked on the way, unless another encoding
    is declared); every problem is raised as :class:`_BadNetworkError`."""
    scan = _Scan(_vehicle_classes())
    parser = expat.ParserCreate()
    parser.StartElementHandler = scan.start
    parser.EndElementHandler = scan.end

    def no_dtd(*_: object) -> None:
        raise _BadNetworkError("a DOCTYPE or entity declaration (SUMO networks have none)")

    parser.StartDoctypeDeclHandler = no_dtd
    parser.EntityDeclHandler = no_dtd
    scan.line = lambda: parser.CurrentLineNumber
    utf8 = codecs.getincrementaldecoder("utf-8")()
    check_utf8 = True
    total = lines = 0
    with _open(path) as stream:
        while True:
            chunk = _read(stream)
            if total == 0:
                if not chunk.strip():
                    raise _BadNetworkError("empty file" + (" (blank)" if chunk else ""), False)
                m = _ENCODING.match(chunk)
                declared = m.group(1).decode().lower() if m else "utf-8"
                check_utf8 = declared in ("utf-8", "utf8") and not chunk.startswith(
                    (b"\xff\xfe", b"\xfe\xff")
                )
            total += len(chunk)
            if total > MAX_XML_BYTES:
                raise _BadNetworkError(f"more than {MAX_XML_BYTES >> 30} GiB of XML", False)
            if check_utf8:
                try:
                    utf8.decode(chunk, final=not chunk)
                except UnicodeDecodeError as e:
                    at = e.start - (len(e.object) - len(chunk))  # the decoder holds a partial character
                    line = lines + chunk[: max(at, 0)].count(b"\n") + 1
                    raise _BadNetworkError(
                        f"not UTF-8 text (byte 0x{e.object[e.start]:02x} on line {line})", False
                    ) from None
            lines += chunk.count(b"\n")
            try:
                parser.Parse(chunk, not chunk)
            except _BadNetworkError as e:
                if e.malformed:
                    e.args = (f"{e} (line {parser.CurrentLineNumber})",)
                raise
            except expat.ExpatError as e:
                msg = expat.errors.messages.get(e.code, str(e))
                where = f"{msg}, line {e.lineno}, column {e.offset}"
                if scan.root is None:
                    raise _BadNetworkError(f"not an XML file ({where})", False) from None
                kind = "truncated" if e.code in _TRUNCATED else "bad"
                raise _BadNetworkError(f"{kind} XML ({where})") from None
            if not chunk:
                return scan


def _read(stream: BinaryIO) -> bytes:
    try:
        return stream.read(CHUNK)
    except (gzip.BadGzipFile, zlib.error) as e:
        raise _BadNetworkError(f"corrupt gzip data ({e})", False) from None
    except EOFError:
        raise _BadNetworkError("truncated gzip data", False) from None
    except OSError as e:
        raise _BadNetworkError(f"cannot be read ({e.strerror or e})", False) from None


def _check_structure(scan: _Scan) -> None:
    if not scan.edges:
        raise _BadNetworkError("no <edge> elements")
    if all(e.function == "internal" for e in scan.edges.values()):
        raise _BadNetworkError('only internal edges (function="internal"), no roads between junctions')
    if not scan.junctions:
        raise _BadNetworkError("no <junction> elements")
    for eid, e in scan.edges.items():
        for end in (e.start, e.end):
            if end is not None and end not in scan.junctions:
                raise _BadNetworkError(f"edge {eid!r} (line {e.line}): junction {end!r} is not defined")
    for start, end, from_lane, to_lane, via, line in scan.connections:
        where = f"connection {start!r} -> {end!r} (line {line})"
        for eid, lane in ((start, from_lane), (end, to_lane)):
            edge = scan.edges.get(eid)
            if edge is None:
                raise _BadNetworkError(f"{where}: edge {eid!r} is not defined")
            if int(lane) >= len(edge.lanes):
                raise _BadNetworkError(f"{where}: lane {lane} of edge {eid!r}, which has {len(edge.lanes)}")
        if via is not None and via not in scan.lanes:
            raise _BadNetworkError(f"{where}: via lane {via!r} is not defined")
    if not any(lane.car for lane in scan.lanes.values()):
        raise _BadNetworkError("the network has no lanes that vehicles may drive on", False)


def _check_routable(scan: _Scan, min_trip_m: float) -> None:
    """Some car route (a chain of car lanes over connections, one edge or more) must link
    junctions at least ``min_trip_m`` apart in a straight line, as randomTrips asks."""
    car_edges = {
        eid
        for eid, e in scan.edges.items()
        if e.function == "normal" and any(scan.lanes[lid].car for lid in e.lanes)
    }
    succ: dict[str, set[str]] = {eid: set() for eid in car_edges}
    for start, end, from_lane, to_lane, _, _ in scan.connections:
        if start in car_edges and end in car_edges:
            a, b = scan.edges[start].lanes[int(from_lane)], scan.edges[end].lanes[int(to_lane)]
            if scan.lanes[a].car and scan.lanes[b].car:
                succ[start].add(end)
    for source in car_edges:
        x0, y0 = scan.junctions[scan.edges[source].start or ""]
        seen, todo = {source}, deque([source])
        while todo:
            edge = todo.popleft()
            x1, y1 = scan.junctions[scan.edges[edge].end or ""]
            if math.hypot(x1 - x0, y1 - y0) >= min_trip_m:
                return
            for nxt in succ[edge] - seen:
                seen.add(nxt)
                todo.append(nxt)
    raise _BadNetworkError(
        f"no car route possible: no chain of car lanes links junctions {min_trip_m:g} m apart "
        "(traffic demand cannot be generated)",
        False,
    )
