"""Malformed-input corpus for the SUMO network reader (``int2planner generate --network FILE``).

Every case starts from a small *valid* network made here with netgenerate (a 2 x 2 grid of
120 m blocks, two lanes and a sidewalk per direction, traffic lights) and breaks it in one way:
not XML, truncated, not gzip, not UTF-8, another SUMO file, missing elements or attributes,
lane shapes with NaN / one point / text, zero lengths, huge coordinates, duplicate ids,
references to nothing, no drivable lane, no car route... ``tests/test_malformed_network.py``
runs ``generate`` on each (exit 2, one line naming the file and ``Case.expect``, no output
folder). ``python tests/malformed_corpus.py --table`` prints this corpus's table with the others
(docs/robustness.md).
"""

from __future__ import annotations

import gzip
import re
import subprocess
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from tempfile import TemporaryDirectory

Build = Callable[[Path], Path]


@dataclass(frozen=True)
class Case:
    """One malformed network: ``build(folder)`` writes it and returns the ``--network`` path
    (which the error must name); ``expect`` is a fragment of the one-line reason."""

    name: str
    what: str
    expect: str
    build: Build


@lru_cache(maxsize=1)
def base_network() -> bytes:
    """The valid network every case breaks (netgenerate, fixed options, no random choices)."""
    from int2planner.sources.sumo.tools import binary, sumo_env

    with TemporaryDirectory() as tmp:
        out = Path(tmp) / "base.net.xml"
        cmd = [binary("netgenerate"), "--grid", "--grid.number", "2", "--grid.length", "120"]
        cmd += ["--grid.attach-length", "60", "--default.lanenumber", "2", "--default.speed", "13.89"]
        cmd += ["--sidewalks.guess", "true", "--tls.guess", "true", "--no-turnarounds", "true"]
        cmd += ["--no-warnings", "true", "--seed", "1", "-o", str(out)]
        subprocess.run(cmd, check=True, capture_output=True, env=sumo_env())
        return out.read_bytes()


def write_base(folder: Path, name: str = "base.net.xml") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_bytes(base_network())
    return path


def _raw(data: bytes | Callable[[bytes], bytes], name: str = "bad.net.xml") -> Build:
    def build(folder: Path) -> Path:
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / name
        path.write_bytes(data(base_network()) if callable(data) else data)
        return path

    return build


def _xml(change: Callable[[ET.Element], object], name: str = "bad.net.xml") -> Build:
    """The base network parsed, changed in place by ``change(root)`` and written back."""

    def mutate(data: bytes) -> bytes:
        root = ET.fromstring(data)
        change(root)
        return ET.tostring(root, encoding="utf-8", xml_declaration=True)

    return _raw(mutate, name)


def _lane(root: ET.Element, lane_id: str = "A0A1_1") -> ET.Element:
    lane = root.find(f"edge/lane[@id='{lane_id}']")
    assert lane is not None, lane_id
    return lane


def _set(lane_id: str = "A0A1_1", tag: str = "lane", **attrs: str) -> Callable[[ET.Element], None]:
    def change(root: ET.Element) -> None:
        el = _lane(root, lane_id) if tag == "lane" else root.find(f"{tag}[@id='{lane_id}']")
        assert el is not None
        for k, v in attrs.items():
            if v == "":
                el.attrib.pop(k, None)
            else:
                el.set(k, v)

    return change


def _remove(root: ET.Element, tag: str, keep: Callable[[ET.Element], bool] = lambda e: False) -> None:
    for el in root.findall(tag):
        if not keep(el):
            root.remove(el)


def _only_internal(root: ET.Element) -> None:
    _remove(root, "edge", lambda e: e.get("function") == "internal")
    _remove(root, "connection")


def _sidewalks_only(root: ET.Element) -> None:
    for lane in root.iter("lane"):
        lane.attrib.pop("disallow", None)
        lane.set("allow", "pedestrian")


def _duplicate(tag: str, ident: str) -> Callable[[ET.Element], None]:
    def change(root: ET.Element) -> None:
        el = root.find(f"{tag}[@id='{ident}']")
        assert el is not None
        root.append(el)

    return change


def _first_connection(**attrs: str) -> Callable[[ET.Element], None]:
    def change(root: ET.Element) -> None:
        conn = root.find("connection[@from='A0A1']")
        assert conn is not None
        conn.attrib.update(attrs)

    return change


def _no_lanes(root: ET.Element) -> None:
    edge = root.find("edge[@id='A0A1']")
    assert edge is not None
    for lane in edge.findall("lane"):
        edge.remove(lane)


def _gzip_corrupt(data: bytes) -> bytes:
    z = bytearray(gzip.compress(data, mtime=0))
    for k in range(len(z) // 2, len(z) // 2 + 8):
        z[k] ^= 0xFF
    return bytes(z)


def _not_utf8(data: bytes) -> bytes:
    return data.replace(b'<edge id="A0A1"', b'<edge name="Stra\xdfe" id="A0A1"', 1)


ROUTES = b"""<?xml version="1.0"?>
<routes>
  <vehicle id="v0" depart="0"><route edges="A0A1"/></vehicle>
</routes>
"""
ADDITIONAL = b'<additional>\n  <busStop id="s" lane="A0A1_1" startPos="5" endPos="20"/>\n</additional>\n'
OSM = b'<?xml version=\'1.0\'?>\n<osm version="0.6">\n  <node id="1" lat="60.1" lon="24.9"/>\n</osm>\n'
LAUGHS = (
    b'<?xml version="1.0"?>\n<!DOCTYPE net [<!ENTITY a "aaaaaaaaaa">'
    + b"".join(f'<!ENTITY {chr(98 + k)} "{("&" + chr(97 + k) + ";") * 10}">'.encode() for k in range(8))
    + b"]>\n<net>&i;</net>\n"
)
ONE_ROAD = b"""<?xml version="1.0" encoding="UTF-8"?>
<net version="1.20" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance">
    <location netOffset="0.00,0.00" convBoundary="0.00,0.00,100.00,0.00"/>
    <edge id="road" from="a" to="b" priority="-1">
        <lane id="road_0" index="0" speed="13.89" length="100.00" shape="0.00,-1.60 100.00,-1.60"/>
    </edge>
    <junction id="a" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes=""/>
    <junction id="b" type="dead_end" x="100.00" y="0.00" incLanes="road_0" intLanes=""/>
</net>
"""


def _missing(folder: Path) -> Path:
    return folder / "missing.net.xml"


def _directory(folder: Path) -> Path:
    path = folder / "folder.net.xml"
    path.mkdir(parents=True)
    return path


def all_cases() -> list[Case]:
    """Every case: the file, its XML, its elements and attributes, then what it cannot do."""
    half = lambda b: b[: len(b) // 2]  # noqa: E731
    lane = "lane 'A0A1_1'"
    return [
        # the file
        Case("missing-file", "no such file", "file not found", _missing),
        Case("directory", "a folder named x.net.xml", "not a file", _directory),
        Case(
            "wrong-suffix",
            "a valid network named .xml",
            "expected a SUMO .net.xml file",
            _raw(bytes, "net.xml"),
        ),
        Case("empty-file", "a file of 0 bytes", "empty file", _raw(b"")),
        Case("blank-file", "only blank lines", "empty file (blank)", _raw(b"\n  \n\n")),
        Case(
            "not-xml",
            "a line of plain text",
            "not an XML file (syntax error",
            _raw(b"this is not a network\n"),
        ),
        Case("binary", "bytes 0 to 255", "not UTF-8 text (byte 0x80", _raw(bytes(range(256)))),
        Case("not-utf8", "an edge name in Latin-1 (0xdf)", "not UTF-8 text (byte 0xdf", _raw(_not_utf8)),
        Case(
            "gzip-not-gzip",
            "plain XML named .net.xml.gz",
            "named .gz but not gzip data",
            _raw(bytes, "bad.net.xml.gz"),
        ),
        Case(
            "gzip-truncated",
            "gzip data cut at half",
            "truncated gzip data",
            _raw(lambda b: half(gzip.compress(b, mtime=0)), "bad.net.xml.gz"),
        ),
        Case(
            "gzip-corrupt",
            "8 bytes flipped inside the gzip stream",
            "corrupt gzip data",
            _raw(_gzip_corrupt, "bad.net.xml.gz"),
        ),
        Case(
            "gzip-misnamed",
            "gzip data named .net.xml",
            "gzip data in a file not named .gz",
            _raw(lambda b: gzip.compress(b, mtime=0)),
        ),
        # its XML
        Case("truncated", "cut at half its length", "truncated XML", _raw(half)),
        Case(
            "truncated-in-tag",
            "cut inside a <lane> tag",
            "truncated XML (unclosed token",
            _raw(lambda b: b[: b.index(b'<lane id="A0A1_1"') + 10]),
        ),
        Case(
            "trailing-junk",
            "a second <net> after the first",
            "bad XML (junk after document element",
            _raw(lambda b: b + b"<net/>\n"),
        ),
        Case(
            "entity-bomb",
            "a DOCTYPE with nested entities (billion laughs)",
            "a DOCTYPE or entity declaration",
            _raw(LAUGHS),
        ),
        Case(
            "routes-file",
            "a SUMO routes file named .net.xml",
            "root element <routes> (a SUMO routes or trips file)",
            _raw(ROUTES),
        ),
        Case(
            "additional-file",
            "a SUMO additional file named .net.xml",
            "root element <additional>",
            _raw(ADDITIONAL),
        ),
        Case(
            "osm-file",
            "an OpenStreetMap extract named .net.xml",
            "an OpenStreetMap file; convert it with netconvert",
            _raw(OSM),
        ),
        # its elements
        Case(
            "no-edges",
            "every <edge> and <connection> removed",
            "no <edge> elements",
            _xml(lambda r: (_remove(r, "edge"), _remove(r, "connection"))),
        ),
        Case("edge-without-lanes", "edge A0A1 with no <lane>", "edge 'A0A1' has no lanes", _xml(_no_lanes)),
        Case(
            "no-junctions",
            "every <junction> removed",
            "no <junction> elements",
            _xml(lambda r: _remove(r, "junction")),
        ),
        Case(
            "only-internal-edges",
            'only function="internal" edges left',
            "only internal edges",
            _xml(_only_internal),
        ),
        Case(
            "edge-no-id",
            "an <edge> without id",
            "an <edge> has no id",
            _xml(lambda r: r.find("edge[@id='A0A1']").attrib.pop("id")),
        ),
        Case(
            "edge-no-from",
            "a road edge without from",
            "edge 'A0A1': no from/to junction",
            _xml(_set("A0A1", "edge", **{"from": ""})),
        ),
        Case(
            "edge-unknown-junction",
            "edge A0A1 ends at an undefined junction",
            "junction 'nowhere' is not defined",
            _xml(_set("A0A1", "edge", to="nowhere")),
        ),
        Case(
            "duplicate-edge-id",
            "edge A0A1 twice",
            "duplicate edge id 'A0A1'",
            _xml(_duplicate("edge", "A0A1")),
        ),
        Case(
            "duplicate-lane-id",
            "two lanes with id A0A1_1",
            "duplicate lane id 'A0A1_1'",
            _xml(_set("A0A1_2", id="A0A1_1")),
        ),
        Case(
            "duplicate-junction-id",
            "junction A0 twice",
            "duplicate junction id 'A0'",
            _xml(_duplicate("junction", "A0")),
        ),
        Case(
            "connection-unknown-edge",
            "a connection to an undefined edge",
            "edge 'nope' is not defined",
            _xml(_first_connection(to="nope")),
        ),
        Case(
            "connection-bad-lane",
            "a connection from lane 9 of a 3-lane edge",
            "lane 9 of edge 'A0A1', which has 3",
            _xml(_first_connection(fromLane="9")),
        ),
        Case(
            "connection-lane-text",
            "a connection with fromLane 'left'",
            "fromLane 'left' is not a lane number",
            _xml(_first_connection(fromLane="left")),
        ),
        Case(
            "connection-unknown-via",
            "a connection via an undefined lane",
            "via lane ':nope_0' is not defined",
            _xml(_first_connection(via=":nope_0")),
        ),
        # its attributes
        Case("lane-no-shape", "a lane without shape", f"{lane} has no shape", _xml(_set(shape=""))),
        Case(
            "lane-shape-nan",
            "a lane point x = nan",
            f"{lane} shape point 0: nan is not finite",
            _xml(_set(shape="nan,95.2 89.6,160.5")),
        ),
        Case(
            "lane-shape-inf",
            "a lane point y = inf",
            f"{lane} shape point 1: inf is not finite",
            _xml(_set(shape="89.6,95.2 89.6,inf")),
        ),
        Case(
            "lane-shape-one-point",
            "a lane shape of one point",
            f"{lane} shape: 1 point(s), expected at least 2",
            _xml(_set(shape="89.6,95.2")),
        ),
        Case(
            "lane-shape-text",
            "a lane shape of words",
            f"{lane} shape: point 0 'left' is not x,y or x,y,z",
            _xml(_set(shape="left right")),
        ),
        Case(
            "lane-shape-letters",
            "a lane point 'a,b'",
            f"{lane} shape point 0: 'a' is not a number",
            _xml(_set(shape="a,b 1,2")),
        ),
        Case(
            "lane-shape-1d",
            "a lane shape of bare numbers",
            "point 0 '89.6' is not x,y or x,y,z",
            _xml(_set(shape="89.6 95.2")),
        ),
        Case("lane-shape-empty", 'shape=""', f"{lane} has no shape", _xml(_set(shape=" "))),
        Case(
            "lane-zero-length",
            "length 0 and two equal points",
            f"{lane}: length 0, expected > 0",
            _xml(_set(length="0.00", shape="89.6,95.2 89.6,95.2")),
        ),
        Case(
            "lane-points-coincide",
            "a road lane whose points coincide",
            "all 2 points coincide (a zero-length lane)",
            _xml(_set(shape="89.6,95.2 89.6,95.2")),
        ),
        Case(
            "lane-length-text",
            "length 'long'",
            f"{lane} length: 'long' is not a number",
            _xml(_set(length="long")),
        ),
        Case(
            "lane-length-negative", "length -5", f"{lane}: length -5, expected > 0", _xml(_set(length="-5"))
        ),
        Case("lane-speed-zero", "speed 0", f"{lane}: speed 0, expected > 0", _xml(_set(speed="0"))),
        Case("lane-speed-nan", "speed nan", f"{lane} speed: nan is not finite", _xml(_set(speed="nan"))),
        Case(
            "lane-width-negative", "width -3.2", f"{lane}: width -3.2, expected > 0", _xml(_set(width="-3.2"))
        ),
        Case(
            "lane-index-text",
            "index 'first'",
            f"{lane}: index 'first' is not a lane number",
            _xml(_set(index="first")),
        ),
        Case(
            "lane-unknown-class",
            'allow="hovercraft"',
            "allow: unknown vehicle class 'hovercraft'",
            _xml(_set(allow="hovercraft", disallow="")),
        ),
        Case(
            "huge-coordinates",
            "a lane point x = 1e300",
            "1e300 is beyond ±1e+08 m",
            _xml(_set(shape="1e300,95.2 89.6,160.5")),
        ),
        Case(
            "junction-far-away",
            "junction A0 at x = 1e12",
            "junction 'A0' x: 1e12 is beyond ±1e+08 m",
            _xml(_set("A0", "junction", x="1e12")),
        ),
        Case(
            "offset-nan",
            "location netOffset nan",
            "<location> netOffset: nan is not finite",
            _xml(lambda r: r.find("location").set("netOffset", "nan,0.00")),
        ),
        # what it cannot do
        Case(
            "only-sidewalks",
            "every lane allows pedestrians only",
            "no lanes that vehicles may drive on",
            _xml(_sidewalks_only),
        ),
        Case(
            "all-disallowed",
            'every lane disallow="all"',
            "no lanes that vehicles may drive on",
            _xml(lambda r: [ln.set("disallow", "all") for ln in r.iter("lane")]),
        ),
        Case(
            "no-connections",
            "every <connection> removed (120 m blocks)",
            "no car route possible",
            _xml(lambda r: _remove(r, "connection")),
        ),
        Case("one-short-road", "a single 100 m road", "no car route possible", _raw(ONE_ROAD)),
    ]


def table(cases: list[Case]) -> str:
    """The corpus as a Markdown table (docs/robustness.md)."""
    out = [
        f"### SUMO networks (`generate --network FILE`): {len(cases)} cases",
        "",
        "| case | what is malformed | expected outcome |",
        "|---|---|---|",
    ]
    for c in cases:
        expect = c.expect.replace("|", "\\|")
        what = re.sub(r"(<[^>]+>)", r"`\1`", c.what)  # element names, not HTML
        out.append(f"| `{c.name}` | {what} | exit 2, one line: `{expect}` |")
    out.append("")
    return "\n".join(out)
