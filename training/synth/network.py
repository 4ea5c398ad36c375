"""The I-80-like freeway of the SUMO twin, written as plain XML and built with netconvert.

The road runs straight along SUMO's +x axis, so the conversion to the NGSIM frame is a shift and
a sign flip (see `BuiltNetwork`). Longitudinal positions below are in the study frame: metres
from the study segment's entry, growing in the direction of travel.

    y (m): -250          0              260            500   560    610     680
           |-- upstream --|---- aux -------|---- main ------|-----|-down-|-bneck-|
               6 lanes   gore   7 lanes         6 lanes         diverge
                    ramp ↗                                        ↘ off-ramp

- Vehicles are inserted 250 m before the entry and settle there (longer costs simulation time
  in the congested regime, where all of it is queue).
- The on-ramp joins at the gore, at the segment's entry, as a 7th (auxiliary) lane on the
  right, so ramp vehicles enter the study segment in lane 7 as on I-80 and merge inside it;
  the auxiliary lane ends at 260 m and its vehicles must have merged left by then. (With the
  gore upstream of the entry, SUMO's drivers merge at once and the segment sees few merges.)
- An off-ramp leaves from the rightmost lane 60 m past the segment: exiting vehicles move right
  inside the segment, which gives right-hand changes that the merge alone does not.
- The last stretch is the downstream bottleneck: a lower speed limit on all six lanes (like the
  queue from the Bay Bridge toll plaza past I-80's study area). Its capacity is set per regime;
  when demand exceeds it the queue spills back through the segment. Not a lane drop: SUMO's
  drivers then leave the doomed lanes for strategic reasons and come back for speed gain, over
  and over, a ping-pong that real data does not show.

The second layout (`motorway_layout`, kind "motorway") is a German motorway shaped like the highD
recordings: one straight carriageway of 3 lanes of 3.75 m, no ramps, 500 m upstream to settle,
a 900 m study segment (highD sees about 420 m; longer here so that a vehicle at 35 m/s stays
in view for 25 s and gives whole 10 s windows) and 1.1 km beyond it, so that the drivers in view
are not yet near their route's end. Edges: "up" (upstream) then "main".

    y (m): -500                     0                                 900           2000
           |------- upstream -------|----------- main (recorded) -------|---- end ----|
"""

from __future__ import annotations

import subprocess
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from training.synth import tools

LANE_WIDTH_M = 3.6576
"""12 ft, I-80's lane width; the SUMO lanes and the NGSIM reader's markings share it."""

MOTORWAY_LANE_WIDTH_M = 3.75
"""The standard lane of a German motorway (RAA); highD's markings are 3.6-4.0 m apart."""

# Edge ids, in the order a through vehicle passes them.
UPSTREAM, RAMP, AUX, MAIN, OFFRAMP, DOWN, BOTTLENECK = "up", "ramp", "aux", "main", "off", "down", "bneck"

ROUTES: dict[str, tuple[str, ...]] = {
    "main_through": (UPSTREAM, AUX, MAIN, DOWN, BOTTLENECK),
    "main_exit": (UPSTREAM, AUX, MAIN, OFFRAMP),
    "ramp_through": (RAMP, AUX, MAIN, DOWN, BOTTLENECK),
    "ramp_exit": (RAMP, AUX, MAIN, OFFRAMP),
}
"""Named routes through the I-80 network, as edge sequences."""

MOTORWAY_ROUTES: dict[str, tuple[str, ...]] = {"motorway": (UPSTREAM, MAIN)}
"""The motorway layout's only route."""


@dataclass(frozen=True)
class NetworkLayout:
    """Geometry and speed limits of the freeway; lengths are metres in the study frame.

    kind "i80" is the merge described above; kind "motorway" uses only main_lanes, lane_width_m,
    upstream_start_m, study_length_m, end_m and speed_limit_ms (see `motorway_layout`).
    """

    kind: str = "i80"
    main_lanes: int = 6
    lane_width_m: float = LANE_WIDTH_M
    upstream_start_m: float = -250.0  # where vehicles are inserted: 250 m to settle before the gore
    gore_m: float = 0.0  # the on-ramp joins here, at the entry, as the auxiliary lane
    ramp_length_m: float = 300.0
    aux_end_m: float = 260.0  # the auxiliary lane ends here
    study_length_m: float = 500.0  # NGSIM I-80 covers about 503 m
    offramp_m: float = 560.0
    bottleneck_m: float = 610.0
    end_m: float = 680.0
    speed_limit_ms: float = 29.06  # 65 mph
    ramp_speed_ms: float = 20.0
    offramp_speed_ms: float = 18.0
    bottleneck_speed_ms: float = 29.06  # lowered per regime to set the downstream capacity

    def __post_init__(self) -> None:
        if self.kind not in ("i80", "motorway"):
            raise ValueError(f"unknown layout kind {self.kind!r}; known: 'i80', 'motorway'")

    @property
    def aux_lanes(self) -> int:
        """Lanes right of the main lanes inside the study segment: I-80's auxiliary lane, or none."""
        return 1 if self.kind == "i80" else 0

    @property
    def study_edge(self) -> str:
        """The edge at the study entry, whose lanes span the recorded road's full width."""
        return AUX if self.kind == "i80" else MAIN

    @property
    def routes(self) -> dict[str, tuple[str, ...]]:
        """The layout's named routes, as edge sequences."""
        return ROUTES if self.kind == "i80" else MOTORWAY_ROUTES

    def as_dict(self) -> dict:
        """The layout as plain JSON-ready values, for the manifest."""
        return asdict(self)


def motorway_layout() -> NetworkLayout:
    """The highD-like motorway: 3 lanes of 3.75 m, 500 m to settle, 900 m recorded."""
    return NetworkLayout(
        kind="motorway",
        main_lanes=3,
        lane_width_m=MOTORWAY_LANE_WIDTH_M,
        upstream_start_m=-500.0,  # 15 s at 33 m/s: inserted vehicles reach their lanes and speeds
        study_length_m=900.0,
        # Vehicles leave at the end without braking. SL2015 drivers near their route's end stop
        # moving back to the right, so with the end 100 m past the segment the segment's last
        # stretch saw almost only changes to the left (184 left / 27 right in a 15 min run);
        # 1.1 km past it: 170 / 52 (highD 30, 36, 43: 361 / 394).
        end_m=2000.0,
        # 120 km/h, the limit at highD's locations A (recordings 26-43): cars' desired speeds
        # scatter around it (demand.py); location B (recording 01) has none.
        speed_limit_ms=33.33,
    )


@dataclass(frozen=True)
class BuiltNetwork:
    """A generated .net.xml and the affine map from SUMO coordinates to the NGSIM frame.

    NGSIM x (m, lateral from the left road edge, growing right) = left_edge_sumo_y - sumo_y;
    NGSIM y (m, longitudinal from the segment entry) = sumo_x - entry_sumo_x.
    """

    net_file: Path
    layout: NetworkLayout
    entry_sumo_x: float
    left_edge_sumo_y: float

    def to_study_frame(
        self, sumo_x: float | np.ndarray, sumo_y: float | np.ndarray
    ) -> tuple[float | np.ndarray, float | np.ndarray]:
        """Maps SUMO positions (m, scalars or arrays) to NGSIM (x lateral, y longitudinal) in m."""
        return self.left_edge_sumo_y - sumo_y, sumo_x - self.entry_sumo_x

    @property
    def road_width_m(self) -> float:
        """Width from the left edge to the right edge of the study segment's rightmost lane, m."""
        return (self.layout.main_lanes + self.layout.aux_lanes) * self.layout.lane_width_m


def _xml_write(root: ET.Element, path: Path) -> None:
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="UTF-8", xml_declaration=True)


def _motorway_xml(layout: NetworkLayout, work_dir: Path) -> tuple[Path, Path, Path]:
    """The motorway's nodes, edges and connections files (see the module docstring); their paths."""
    nod = ET.Element("nodes")
    for node_id, x in (("n_up", layout.upstream_start_m), ("n_entry", 0.0), ("n_end", layout.end_m)):
        ET.SubElement(nod, "node", id=node_id, x=f"{x:.4f}", y="0.0000", type="priority")
    edg = ET.Element("edges")
    for edge_id, a, b in ((UPSTREAM, "n_up", "n_entry"), (MAIN, "n_entry", "n_end")):
        ET.SubElement(
            edg,
            "edge",
            id=edge_id,
            attrib={"from": a, "to": b},
            numLanes=str(layout.main_lanes),
            speed=f"{layout.speed_limit_ms:.3f}",
            width=f"{layout.lane_width_m:.4f}",
            spreadType="right",  # as for I-80: y = 0 is the left road edge
        )
    con = ET.Element("connections")
    for i in range(layout.main_lanes):
        ET.SubElement(con, "connection", attrib={"from": UPSTREAM, "to": MAIN}, fromLane=str(i), toLane=str(i))
    paths = work_dir / "twin.nod.xml", work_dir / "twin.edg.xml", work_dir / "twin.con.xml"
    for root, path in zip((nod, edg, con), paths, strict=True):
        _xml_write(root, path)
    return paths


def _plain_xml(layout: NetworkLayout, work_dir: Path) -> tuple[Path, Path, Path]:
    """Writes the nodes, edges and connections files; returns their paths."""
    if layout.kind == "motorway":
        return _motorway_xml(layout, work_dir)
    w = layout.lane_width_m
    n = layout.main_lanes
    # Every edge uses spreadType "right": its lanes lie to the right of the node line, so y = 0 is
    # the left road edge throughout and extra lanes (auxiliary, ramps) appear on the right.
    ramp_lat = -(n * w) - 0.5 * w  # centre line of a lane just right of the main lanes
    nodes = {
        "n_up": (layout.upstream_start_m, 0.0),
        "n_gore": (layout.gore_m, 0.0),
        "n_ramp": (layout.gore_m - layout.ramp_length_m, ramp_lat - 40.0),
        "n_auxend": (layout.aux_end_m, 0.0),
        "n_diverge": (layout.offramp_m, 0.0),
        "n_off": (layout.offramp_m + 200.0, -(n * w) - 40.0),
        "n_bneck": (layout.bottleneck_m, 0.0),
        "n_end": (layout.end_m, 0.0),
    }
    nod = ET.Element("nodes")
    for node_id, (x, y) in nodes.items():
        # Plain priority junctions: nothing here should stop a vehicle, merging is done by lane changes.
        ET.SubElement(nod, "node", id=node_id, x=f"{x:.4f}", y=f"{y:.4f}", type="priority")

    def edge(edge_id: str, a: str, b: str, lanes: int, speed: float, shape: str | None = None) -> None:
        attrs = {
            "id": edge_id,
            "from": a,
            "to": b,
            "numLanes": str(lanes),
            "speed": f"{speed:.3f}",
            "width": f"{w:.4f}",
            "spreadType": "right",
            "priority": "10" if edge_id != RAMP else "5",
        }
        if shape:
            attrs["shape"] = shape
        ET.SubElement(edg, "edge", **attrs)

    edg = ET.Element("edges")
    edge(UPSTREAM, "n_up", "n_gore", n, layout.speed_limit_ms)
    # The ramp's node line (its left edge) ends on the right edge of the main lanes, running
    # parallel for its last 80 m, so its lane continues straight into the auxiliary lane.
    rx0, ry0 = nodes["n_ramp"]
    shape = f"{rx0:.2f},{ry0 + 0.5 * w:.2f} {layout.gore_m - 80.0:.2f},{-n * w:.4f} {layout.gore_m:.2f},{-n * w:.4f}"
    edge(RAMP, "n_ramp", "n_gore", 1, layout.ramp_speed_ms, shape)
    edge(AUX, "n_gore", "n_auxend", n + 1, layout.speed_limit_ms)
    edge(MAIN, "n_auxend", "n_diverge", n, layout.speed_limit_ms)
    edge(DOWN, "n_diverge", "n_bneck", n, layout.speed_limit_ms)
    # Likewise the off-ramp leaves from the right edge; left to netconvert, its node line would
    # start at the road's left edge and its lane would cut across all six lanes at the diverge.
    ox1, oy1 = nodes["n_off"]
    shape = f"{layout.offramp_m:.2f},{-n * w:.4f} {layout.offramp_m + 40.0:.2f},{-n * w:.4f} {ox1:.2f},{oy1:.2f}"
    edge(OFFRAMP, "n_diverge", "n_off", 1, layout.offramp_speed_ms, shape)
    edge(BOTTLENECK, "n_bneck", "n_end", n, layout.bottleneck_speed_ms)

    # Explicit connections (SUMO lane 0 is the rightmost), so netconvert guesses nothing.
    con = ET.Element("connections")

    def connect(a: str, b: str, from_lane: int, to_lane: int) -> None:
        ET.SubElement(con, "connection", attrib={"from": a, "to": b}, fromLane=str(from_lane), toLane=str(to_lane))

    for i in range(n):
        connect(UPSTREAM, AUX, i, i + 1)  # the through lanes shift up by one beside the new lane
        connect(AUX, MAIN, i + 1, i)  # the auxiliary lane (0) has no successor: it ends
        connect(MAIN, DOWN, i, i)
        connect(DOWN, BOTTLENECK, i, i)
    connect(RAMP, AUX, 0, 0)
    connect(MAIN, OFFRAMP, 0, 0)

    paths = work_dir / "twin.nod.xml", work_dir / "twin.edg.xml", work_dir / "twin.con.xml"
    for root, path in zip((nod, edg, con), paths, strict=True):
        _xml_write(root, path)
    return paths


def build_network(work_dir: Path, layout: NetworkLayout | None = None) -> BuiltNetwork:
    """Writes the plain XML into work_dir, runs netconvert, and returns the built network."""
    layout = layout or NetworkLayout()
    work_dir = Path(work_dir)
    work_dir.mkdir(parents=True, exist_ok=True)
    nod, edg, con = _plain_xml(layout, work_dir)
    net_file = work_dir / "twin.net.xml"
    cmd = [
        tools.sumo_tool("netconvert"),
        "--node-files", str(nod),
        "--edge-files", str(edg),
        "--connection-files", str(con),
        "--output-file", str(net_file),
        # Keep our coordinates: the study-frame map below relies on them.
        "--offset.disable-normalization", "true",
        "--no-turnarounds", "true",
        # 12 ft lanes: the default 2 decimals would round 3.6576 m to 3.66 m.
        "--precision", "4",
        "--no-warnings", "true",
    ]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, check=False, env=tools.tool_env())
    if done.returncode != 0:
        raise RuntimeError(f"netconvert failed ({done.returncode}): {done.stderr.strip()[-2000:]}")
    entry_x, left_y = _measure_frame(net_file, layout)
    return BuiltNetwork(net_file=net_file, layout=layout, entry_sumo_x=entry_x, left_edge_sumo_y=left_y)


def _measure_frame(net_file: Path, layout: NetworkLayout) -> tuple[float, float]:
    """Reads the built lanes back: the SUMO x of the study entry and the SUMO y of the left edge.

    Checks that the study edge's lanes (I-80: the auxiliary edge's) are straight, parallel to x
    and of the intended width, because the NGSIM conversion assumes exactly that.
    """
    root = ET.parse(net_file).getroot()
    study = layout.study_edge
    edge = next(e for e in root.iter("edge") if e.get("id") == study)
    lanes = sorted(edge.iter("lane"), key=lambda lane: int(lane.get("index")))
    expected = layout.main_lanes + layout.aux_lanes
    if len(lanes) != expected:
        raise RuntimeError(f"edge {study!r} has {len(lanes)} lanes, expected {expected}")
    centres = []
    for lane in lanes:
        points = [tuple(map(float, p.split(","))) for p in lane.get("shape").split()]
        ys = {round(y, 3) for _, y in points}
        if len(ys) != 1:
            raise RuntimeError(f"lane {lane.get('id')} is not parallel to the x axis: {points}")
        if abs(float(lane.get("width", layout.lane_width_m)) - layout.lane_width_m) > 1e-2:  # the net file rounds to cm
            raise RuntimeError(f"lane {lane.get('id')} has width {lane.get('width')}")
        centres.append(points[0][1])
    leftmost = centres[-1]  # SUMO numbers lanes from the right
    left_edge = leftmost + 0.5 * layout.lane_width_m
    steps = [b - a for a, b in zip(centres, centres[1:], strict=False)]
    if any(abs(s - layout.lane_width_m) > 1e-2 for s in steps):
        raise RuntimeError(f"lanes of {study!r} are not {layout.lane_width_m} m apart: {centres}")
    # No normalisation, so the study entry lies at SUMO x = 0 by construction.
    return 0.0, left_edge
