"""Independent readers for the tests of `hitchbench report` (tests/report.rs).

    report_dom.py dom FILE.html      the report's DOM (as Chromium's --dump-dom wrote it) as JSON:
                                     plots with axis labels, series, references, event markers;
                                     table cells with data-key / data-value; warnings; sections
    report_dom.py png FILE.png       width, height, pixel variance and non-white share of a PNG
                                     (decoded here with zlib: 8-bit greyscale/RGB/RGBA, no
                                     interlace, which is what Chromium writes)
    report_dom.py tune FILE.html     the tuning convergence plot's series in data coordinates:
                                     each path's vertices mapped back through the axes' tick
                                     marks (pixel position and label of two ticks per axis),
                                     with the size of a pixel in x and y units
    report_dom.py events FILE.mcap   the /run/events kinds, the /ecu/state changes and the
                                     number of plough bodies (depths_m) and of /plant/state messages of a recording, read
                                     with Python's mcap (+ protobuf support)
"""

import json
import struct
import sys
import zlib
from html.parser import HTMLParser


class Dom(HTMLParser):
    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.plots = []
        self.cells = []
        self.warnings = []
        self.sections = []
        self.event_rows = []
        self.stack = []  # open elements: (tag, attrs)
        self.text_target = None
        self.figure = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        cls = (a.get("class") or "").split()
        self.stack.append((tag, a))
        if tag == "figure" and "plot" in cls:
            sect = [t[1] for t in self.stack if t[0] == "section"]
            self.figure = {
                "signal": a.get("data-signal"),
                "axis": a.get("data-axis"),
                "class": a.get("class"),
                "field": sect[-1].get("data-field") if sect else None,
                "x_label": "",
                "y_label": "",
                "series": [],
                "references": [],
                "events": [],
                "legend": [],
                "caption": "",
            }
            self.plots.append(self.figure)
        elif self.figure is not None and tag == "text" and "axis-label" in cls:
            self.text_target = ("x_label" if "x" in cls else "y_label", self.figure)
        elif self.figure is not None and tag == "figcaption":
            self.text_target = ("caption", self.figure)
        elif self.figure is not None and tag == "path" and "series" in cls:
            d = a.get("d") or ""
            self.figure["series"].append(
                {
                    "label": a.get("data-label"),
                    "points": d.count("L") + d.count("M"),
                    "d": d,
                    "samples": int(a.get("data-samples") or 0),
                }
            )
        elif self.figure is not None and tag == "line" and "reference" in cls:
            self.figure["references"].append(a.get("data-label"))
        elif self.figure is not None and tag == "line" and "event" in cls:
            self.figure["events"].append(a.get("data-kind"))
        elif self.figure is not None and tag == "li" and "data-label" in a:
            self.figure["legend"].append(a.get("data-label"))
        elif tag == "td" and "data-key" in a and "data-value" in a:
            table = next((t for t in reversed(self.stack) if t[0] == "table"), (None, {}))
            row = next((t for t in reversed(self.stack) if t[0] == "tr"), (None, {}))
            sect = [t[1] for t in self.stack if t[0] == "section"]
            self.cells.append(
                {
                    "table": table[1].get("class"),
                    "key": a["data-key"],
                    "run": int(a.get("data-run") or 0),
                    "row": row[1].get("data-row"),
                    "value": json.loads(a["data-value"]),
                    "section": sect[-1] if sect else {},
                }
            )
        elif tag == "div" and "warning" in cls:
            self.warnings.append("")
            self.text_target = ("warning", None)
        elif tag == "section":
            self.sections.append(
                {
                    "class": a.get("class"),
                    "battery": a.get("data-battery"),
                    "field": a.get("data-field"),
                }
            )
        elif tag == "tr" and "event-row" in cls:
            table = next((t for t in reversed(self.stack) if t[0] == "table"), (None, {}))
            self.event_rows.append(
                {"run": table[1].get("data-run-label"), "kind": a.get("data-kind")}
            )

    def handle_endtag(self, tag):
        while self.stack:
            t, _ = self.stack.pop()
            if t == tag:
                break
        if tag == "figure":
            self.figure = None
        if tag in ("text", "figcaption", "div"):
            self.text_target = None

    def handle_data(self, data):
        if self.text_target is None:
            return
        key, fig = self.text_target
        if key == "warning":
            self.warnings[-1] += data
        else:
            fig[key] += data


def dom(path):
    p = Dom()
    with open(path, encoding="utf-8") as f:
        p.feed(f.read())
    return {
        "plots": p.plots,
        "cells": p.cells,
        "warnings": p.warnings,
        "sections": p.sections,
        "event_rows": p.event_rows,
    }


class Figure(HTMLParser):
    """The ticks and series paths of the figures with a given data-signal."""

    def __init__(self, signal):
        super().__init__(convert_charrefs=True)
        self.signal = signal
        self.inside = 0
        self.figures = []
        self.tick = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        cls = (a.get("class") or "").split()
        if tag == "figure" and a.get("data-signal") == self.signal:
            self.inside = 1
            self.figures.append({"x": [], "y": [], "series": []})
        elif self.inside and tag == "figure":
            self.inside += 1
        elif self.inside and tag == "text" and "tick" in cls:
            axis = "x" if "x" in cls else "y"
            pos = float(a["x"] if axis == "x" else a["y"])
            if axis == "y":
                pos -= 4.0  # the label's baseline sits 4 px below its grid line
            self.tick = (axis, pos)
        elif self.inside and tag == "path" and "series" in cls:
            self.figures[-1]["series"].append(
                {
                    "label": a.get("data-label"),
                    "samples": int(a.get("data-samples") or 0),
                    "d": a.get("d") or "",
                }
            )

    def handle_endtag(self, tag):
        if self.inside and tag == "figure":
            self.inside -= 1
        if tag == "text":
            self.tick = None

    def handle_data(self, data):
        if self.tick is not None and data.strip():
            axis, pos = self.tick
            self.figures[-1][axis].append((pos, float(data)))
            self.tick = None


def axis_map(ticks):
    """pixel -> value from the first and last tick."""
    (p0, v0), (p1, v1) = ticks[0], ticks[-1]
    assert p0 != p1, ticks
    per_px = (v1 - v0) / (p1 - p0)
    return (lambda p: v0 + (p - p0) * per_px), abs(per_px)


def tune(path):
    f = Figure("tune-convergence")
    with open(path, encoding="utf-8") as fh:
        f.feed(fh.read())
    assert len(f.figures) == 1, f"{len(f.figures)} convergence plots"
    fig = f.figures[0]
    fx, x_px = axis_map(fig["x"])
    fy, y_px = axis_map(fig["y"])
    series = []
    for s in fig["series"]:
        nums = [float(t) for t in s["d"].replace("M", " ").replace("L", " ").split()]
        pts = [[fx(nums[i]), fy(nums[i + 1])] for i in range(0, len(nums) - 1, 2)]
        series.append({"label": s["label"], "samples": s["samples"], "points": pts})
    return {"x_per_px": x_px, "y_per_px": y_px, "series": series}


def png(path):
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    pos, idat, ihdr = 8, b"", None
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + n]
        if kind == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    w, h, depth, color, _, _, interlace = ihdr
    assert depth == 8 and interlace == 0, ihdr
    channels = {0: 1, 2: 3, 4: 2, 6: 4}[color]
    raw = zlib.decompress(idat)
    stride = w * channels
    prev = bytearray(stride)
    n = total = total2 = nonwhite = 0
    i = 0
    for _ in range(h):
        f = raw[i]
        line = bytearray(raw[i + 1 : i + 1 + stride])
        i += 1 + stride
        for x in range(stride):
            a = line[x - channels] if x >= channels else 0
            b = prev[x]
            c = prev[x - channels] if x >= channels else 0
            if f == 1:
                line[x] = (line[x] + a) & 255
            elif f == 2:
                line[x] = (line[x] + b) & 255
            elif f == 3:
                line[x] = (line[x] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pr = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                line[x] = (line[x] + pr) & 255
        for x in range(0, stride, channels):
            g = sum(line[x : x + min(channels, 3)]) / min(channels, 3)
            total += g
            total2 += g * g
            n += 1
            if g < 200:
                nonwhite += 1
        prev = line
    mean = total / n
    return {
        "width": w,
        "height": h,
        "variance": total2 / n - mean * mean,
        "nonwhite": nonwhite / n,
    }


def events(path):
    sys.path.insert(0, __file__.rsplit("/", 1)[0])
    from mcap.reader import make_reader
    from payload import payload

    kinds, changes, last, bodies, states = [], 0, None, None, 0
    with open(path, "rb") as f:
        r = make_reader(f)
        topics = ["/run/events", "/ecu/state", "/plant/state"]
        for schema, channel, message in r.iter_messages(topics=topics):
            if channel.topic == "/plant/state":
                states += 1
                if bodies is None:
                    bodies = len(payload(schema, channel, message)["depths_m"])
                continue
            d = payload(schema, channel, message)
            if channel.topic == "/run/events":
                kinds.append(d["kind"])
            else:
                key = (d.get("state"), d.get("exit_code"))
                if d.get("state") is not None and key != last:
                    changes += 1
                    last = key
    return {
        "kinds": kinds,
        "ecu_state_changes": changes,
        "bodies": bodies,
        "plant_states": states,
    }


if __name__ == "__main__":
    what, path = sys.argv[1], sys.argv[2]
    print(json.dumps({"dom": dom, "png": png, "events": events, "tune": tune}[what](path)))
