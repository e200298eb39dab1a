"""report.html of replay and validate, opened in a real browser (Debian's headless Chromium).

Each page is rendered twice from its file:// URL with the network closed to it: once to a PNG
screenshot (what a person sees), once with --dump-dom on a copy that carries a probe script,
which records, after the load event, every image's natural size and whether all its pixels
decoded (drawn to a canvas: our PNGs are opaque everywhere, a truncated one is not). The check
fails when an image did not decode (a planted broken image), when the page did not finish
loading, or when an image's size differs from the PNG file written beside it.
Numbers on the page are compared with summary.json and with margins.parquet (read here with
pyarrow and numpy); the paper's section, escaping of URDF names, --no-plots and a field added to
the schema are checked on real replays and validates of the reference bag and of generated bags.
"""
from __future__ import annotations

import base64
import json
import math
import re
import subprocess
from dataclasses import replace
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pace
import pytest
from robots import PinArm, pin_lambda_min, pr2_arm_text, serial_urdf
from test_replay import BASE, PR2_JOINTS, REFERENCE, TIP, read_table, rosbags_ticks, write_bag

pytestmark = pytest.mark.slow

CHROMIUM = Path("/usr/bin/chromium")
needs_chromium = pytest.mark.skipif(
    not CHROMIUM.exists(), reason="headless Chromium is not installed (/usr/bin/chromium; "
    "apt-get install chromium, which .ci/run does when it is missing)")

PROBE = """<script>
function widest() {  // the widest table as laid out, in CSS px
  var w = 0, ts = document.getElementsByTagName("table");
  for (var i = 0; i < ts.length; i++) w = Math.max(w, ts[i].getBoundingClientRect().width);
  return w;
}
window.addEventListener("load", function () {
  var out = [];
  for (var i = 0; i < document.images.length; i++) {
    var im = document.images[i], w = im.naturalWidth, h = im.naturalHeight;
    var r = {src: (im.getAttribute("src") || "").slice(0, 30), complete: im.complete,
             width: w, height: h, alt: im.alt, opaque: 0, pixels: w * h, varied: false};
    try {  // decode every pixel: a truncated PNG still has its header's size
      var c = document.createElement("canvas");
      c.width = w; c.height = h;
      var g = c.getContext("2d");
      g.drawImage(im, 0, 0);
      var d = g.getImageData(0, 0, Math.max(w, 1), Math.max(h, 1)).data;
      for (var k = 0; k < d.length; k += 4) {
        if (d[k + 3] === 255) r.opaque++;
        if (d[k] !== d[0] || d[k + 1] !== d[1] || d[k + 2] !== d[2]) r.varied = true;
      }
    } catch (e) { r.error = String(e); }
    out.push(r);
  }
  var p = document.createElement("pre");
  p.id = "probe-result";
  p.textContent = JSON.stringify({ready: document.readyState, images: out,
                                  scrollWidth: document.documentElement.scrollWidth,
                                  innerWidth: window.innerWidth, widest: widest()});
  document.body.appendChild(p);
});
</script>"""

# a 6-joint serial arm whose elbow (j3) straightens twice: lambda_min dips into D
SIX = [("revolute", "0 0 0.1", "0 0 0", "0 0 1"), ("revolute", "0 0 0.2", "0 0 0", "0 1 0"),
       ("revolute", "0.8 0 0", "0 0 0", "0 1 0"), ("revolute", "0.7 0 0", "0 0 0", "1 0 0"),
       ("revolute", "0 0 0", "0 0 0", "0 1 0"), ("revolute", "0 0 0", "0 0 0", "1 0 0")]
SIX_NAMES = [f"j{k}" for k in range(1, 7)]


def six_q(k: int) -> list[float]:
    s = k / 30
    return [0.3 * math.sin(s), 0.4 + 0.2 * math.cos(0.7 * s), 0.9 * math.cos(0.5 * s),
            0.3 * math.sin(0.4 * s), 0.9 + 0.3 * math.sin(0.3 * s), 0.2]


# -- the browser --------------------------------------------------------------------------------
def chromium(tmp: Path, url: str, *mode: str, width: int = 1280) -> subprocess.CompletedProcess:
    """One headless Chromium run with a fresh profile, ``width`` px wide; no network
    (background services off, every host name unresolvable)."""
    profile = tmp / f"profile-{len(list(tmp.glob('profile-*')))}"
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
           "--no-first-run", "--disable-background-networking", "--disable-component-update",
           "--disable-sync", "--host-resolver-rules=MAP * ~NOTFOUND",
           f"--user-data-dir={profile}", f"--window-size={width},4000", *mode, url]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=pace.timeout(300))
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc


def render(page: Path, tmp: Path, width: int = 1280) -> tuple[str, dict, Path]:
    """(rendered DOM, probe result, screenshot) of ``page`` in a window ``width`` px wide."""
    tmp.mkdir(parents=True, exist_ok=True)
    shot = tmp / "screenshot.png"
    chromium(tmp, page.resolve().as_uri(), f"--screenshot={shot}", width=width)
    assert shot.is_file()
    probed = page.parent / f".probe-{page.name}"  # beside the page: same directory, same URLs
    text = page.read_text(encoding="utf-8")
    assert text.count("</body>") == 1
    probed.write_text(text.replace("</body>", PROBE + "</body>"), encoding="utf-8")
    try:
        dom = chromium(tmp, probed.resolve().as_uri(), "--dump-dom", width=width).stdout
    finally:
        probed.unlink()
    m = re.search(r'<pre id="probe-result">(.*?)</pre>', dom, re.S)
    assert m, "the page did not finish loading (no probe result in the rendered DOM)"
    import html

    return dom, json.loads(html.unescape(m.group(1))), shot


def png_size(path: Path) -> tuple[int, int]:
    from PIL import Image

    with Image.open(path) as im:
        return im.size


def check_images(probe: dict, expected: dict[str, tuple[int, int]]) -> None:
    """Every image of the page decoded, and exactly the expected PNGs (alt = file name) at their
    own size; AssertionError naming what is wrong otherwise."""
    assert probe["ready"] == "complete", probe["ready"]
    images = probe["images"]
    broken = [im for im in images if not (im["complete"] and im["width"] > 0 and im["height"] > 0
                                          and "error" not in im and im["varied"]
                                          and im["opaque"] == im["pixels"])]
    assert not broken, f"images that did not decode: {broken}"
    assert all(im["src"].startswith("data:image/png;base64,") for im in images), images
    got = {im["alt"]: (im["width"], im["height"]) for im in images}
    assert got == expected, (got, expected)


def check_screenshot(shot: Path, width: int = 1280) -> None:
    """What Chromium drew: the requested size, not blank, and the inline CSS applied (the
    verdict box is tinted green, amber or red, colours only the stylesheet gives)."""
    from PIL import Image

    with Image.open(shot) as im:
        assert im.size == (width, 4000)
        px = np.asarray(im.convert("RGB")).astype(int)
    assert px.std() > 10
    top = px[:600].reshape(-1, 3)
    tints = {(230, 244, 234), (255, 244, 214), (253, 236, 234)}  # .ok, .warn, .bad
    assert any(np.all(top == t, axis=1).sum() > 5000 for t in tints)
    assert len(np.unique(px[::4, ::4].reshape(-1, 3), axis=0)) > 500  # plots drawn


class Cells(HTMLParser):
    """Table rows of a rendered DOM: for every <tr>, its attributes and its cells
    (attributes, text)."""

    def __init__(self):
        super().__init__()
        self.rows: list[tuple[dict, list[tuple[dict, str]]]] = []
        self._cell = None
        self.tags: list[tuple[str, dict]] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append((tag, a))
        if tag == "tr":
            self.rows.append((a, []))
        elif tag in ("td", "th") and self.rows:
            self._cell = (a, [])
        elif tag == "br" and self._cell is not None:
            self._cell[1].append("\n")

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.rows[-1][1].append((self._cell[0], "".join(self._cell[1]).strip()))
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell[1].append(data)

    def row(self, **attrs) -> list[tuple[dict, str]]:
        hits = [cells for a, cells in self.rows if all(a.get(k) == v for k, v in attrs.items())]
        assert len(hits) == 1, (attrs, len(hits))
        return hits[0]


def parse(dom: str) -> Cells:
    p = Cells()
    p.feed(dom)
    return p


def number(text: str) -> float:
    """The leading number of a cell ('0.0856 rad' -> 0.0856; 'unbounded' -> inf)."""
    if text.startswith("unbounded"):
        return math.inf
    return float(text.split()[0])


def field_cell(cells, name: str) -> str:
    hits = [t for a, t in cells if a.get("data-field") == name]
    assert len(hits) == 1, name
    return hits[0]


def main(argv) -> int:
    from singularity_monitor.commands.main import main as m

    return m([str(a) for a in argv])


# -- fixtures -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    if not (REFERENCE / "metadata.yaml").is_file():
        pytest.skip("no reference bag")
    out = tmp_path_factory.mktemp("report-replay")
    assert main(["replay", REFERENCE, "--out", out, "--joint-uncertainty", "0.1",
                 "--translation-uncertainty", "0.01", "--rotation-uncertainty", "0.05"]) == 0
    return out, json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def validated(tmp_path_factory):
    """validate on a short PR2 bag (the tracer's test curve of test_replay, 160 ticks)."""
    tmp = tmp_path_factory.mktemp("report-validate")
    bag = write_bag(tmp / "bag", n=160, specials=False)
    out = tmp / "out"
    assert main(["validate", bag, "--out", out, "--exact-steps", "3",
                 "--translation-uncertainty", "0.05"]) == 0
    return out, json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def six_bag(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("six")
    return write_bag(tmp / "bag", n=200, urdf=serial_urdf(SIX, name="six"), specials=False,
                     names=SIX_NAMES, qfun=six_q)


# -- tests --------------------------------------------------------------------------------------
@needs_chromium
def test_replay_report_renders_with_every_plot(replayed, tmp_path):
    out, s = replayed
    assert "report.html" in s["files"]
    pngs = [f for f in s["files"] if f.endswith(".png")]
    assert len(pngs) >= 4
    dom, probe, shot = render(out / "report.html", tmp_path)
    check_images(probe, {f: png_size(out / f) for f in pngs})
    check_screenshot(shot)
    assert not list(out.glob("*.part"))


@needs_chromium
def test_the_image_check_catches_a_broken_image(replayed, tmp_path):
    """The same page with one plot's bytes cut short: the browser cannot decode it, and the
    check says so (the check is not vacuous)."""
    out, s = replayed
    page = tmp_path / "broken.html"
    text = (out / "report.html").read_text(encoding="utf-8")
    first = re.search(r'src="data:image/png;base64,([^"]+)"', text)
    data = base64.b64decode(first.group(1))
    cut = base64.b64encode(data[:200]).decode()
    page.write_text(text.replace(first.group(1), cut, 1), encoding="utf-8")
    pngs = [f for f in s["files"] if f.endswith(".png")]
    _, probe, _ = render(page, tmp_path / "r")
    with pytest.raises(AssertionError, match="did not decode"):
        check_images(probe, {f: png_size(out / f) for f in pngs})
    assert sum(1 for im in probe["images"] if im["opaque"] < im["pixels"]) == 1


@needs_chromium
def test_the_image_check_catches_an_image_outside_the_page(replayed, tmp_path):
    """An image referenced by a relative file name (not embedded) is not self-contained: the
    check refuses it even when the file is there and loads."""
    out, s = replayed
    page = out / "relative.html"
    text = (out / "report.html").read_text(encoding="utf-8")
    first = re.search(r'src="(data:image/png;base64,[^"]+)"', text)
    page.write_text(text.replace(first.group(1), "lambda_min.png", 1), encoding="utf-8")
    try:
        _, probe, _ = render(page, tmp_path)
    finally:
        page.unlink()
    pngs = [f for f in s["files"] if f.endswith(".png")]
    with pytest.raises(AssertionError):
        check_images(probe, {f: png_size(out / f) for f in pngs})


def test_page_is_self_contained(replayed):
    out, _ = replayed
    p = parse((out / "report.html").read_text(encoding="utf-8"))
    tags = {t for t, _ in p.tags}
    assert "script" not in tags and "link" not in tags and "iframe" not in tags
    for tag, a in p.tags:
        for k, v in a.items():
            if k in ("src", "href", "srcset", "data", "poster"):
                assert tag == "img" and k == "src" and v.startswith("data:image/png;base64,"), \
                    (tag, k, v[:60])
    text = (out / "report.html").read_text(encoding="utf-8")
    assert "http://" not in text and "https://" not in text and "@import" not in text


@needs_chromium
def test_replay_numbers_on_the_page(replayed, tmp_path):
    """The rendered page shows summary.json's numbers, and the largest |dlambda| per element
    computed here from margins.parquet."""
    out, s = replayed
    dom, _, _ = render(out / "report.html", tmp_path)
    p = parse(dom)
    cell = lambda key: p.row(id=f"summary-{key}")[1][1]
    assert cell("ticks") == str(s["ticks"])
    assert cell("robot") == s["robot"] == "pr2_left_arm"
    assert f"{s['base_link']} → {s['tip_link']}" in cell("chain")
    assert float(cell("lambda_0")) == s["lambda_0"]
    assert cell("reference") == s["reference"] and cell("rows") == s["rows"]
    assert number(cell("duration")) == pytest.approx(s["duration_s"], abs=1e-3)
    lam = cell("lambda_min")
    assert number(lam) == pytest.approx(s["lambda_min"]["min"], rel=1e-3)
    assert f"t = {s['lambda_min']['t']:.2f} s" in lam and f"tick {s['lambda_min']['tick']}" in lam
    assert cell("singular").startswith(f"{s['lambda_min']['singular_ticks']} of {s['ticks']}")
    assert "mixed" in cell("lambda_unit")

    head, data = read_table(out / "margins.parquet")
    for group in ("joints", "virtual_joints"):
        for key, entry in s[group].items():
            cells = p.row(**{"data-element": key})
            assert number(field_cell(cells, "margin")) == pytest.approx(
                math.inf if entry["min_margin"] is None else entry["min_margin"], rel=1e-3)
            col = data[:, head.index(f"dlambda/{key}")]
            want = col[np.argmax(np.abs(col))]
            got = number(field_cell(cells, "dlambda"))
            assert got == pytest.approx(want, rel=1e-3, abs=1e-12), key
    outside = data[:, head.index("lambda_min")] >= s["lambda_0"]
    for key, attr, group in (("joint", "bottleneck_joint", "joints"),
                             ("virtual", "bottleneck_virtual_joint", "virtual_joints")):
        b = s[attr]
        cells = p.row(id=f"bottleneck-{key}")  # the paper's bottleneck, by its estimate
        assert cells[1][1] == b["name"]
        assert number(field_cell(cells, "margin")) == pytest.approx(b["margin"], rel=1e-3)
        assert field_cell(cells, "margin").endswith(b["unit"])
        # the guarantee leads: the smallest certified radius of the group over the ticks
        # outside D, read here from margins.parquet
        mins = {k: data[outside, head.index(f"certified/{k}")].min() for k in s[group]}
        want = min(mins, key=mins.get)
        cells = p.row(id=f"bottleneck-{key}-certified")
        assert cells[1][1] == want
        assert number(field_cell(cells, "certified")) == pytest.approx(mins[want], rel=1e-3)
        verdict = re.search(r'id="verdict">(.*?)</div>', dom, re.S).group(1)
        assert f"smallest certified radius {mins[want]:.4g}" in verdict and want in verdict
    table = dom.split('id="bottleneck-joint"')[0].rsplit("<table", 1)[1]
    assert "first-order estimate" in table  # the margin's column header
    assert table.index("certified radius") < table.index("first-order estimate")


@needs_chromium
def test_uncertainty_on_the_page(replayed, tmp_path):
    """--joint-uncertainty 0.1 rad exceeds the elbow's smallest margin (0.0856 rad): its cell is
    marked and the verdict says the uncertainty may reach D; translation 0.01 m is below every
    translation margin, so no t* cell is marked."""
    out, s = replayed
    assert s["uncertainty"] == {"joint": 0.1, "translation": 0.01, "rotation": 0.05}
    dom, _, _ = render(out / "report.html", tmp_path)
    p = parse(dom)
    below = {a.get("data-element") for a, cells in p.rows
             for c, _ in cells if "below" in c.get("class", "").split()}
    below |= {c.get("data-element") for _, cells in p.rows for c, _ in cells
              if "below" in c.get("class", "").split()}
    below.discard(None)
    def low(entry, u):  # any summarised number (first-order, certified, ...) at or below u
        return any(v is not None and v <= u for k, v in entry.items() if k.startswith("min_"))

    want = {k for k, e in s["joints"].items() if low(e, 0.1)}
    want |= {k for k, e in s["virtual_joints"].items()
             if low(e, 0.01 if k.rsplit("/", 1)[1].startswith("t") else 0.05)}
    assert want and "l_elbow_flex_joint" in want
    assert below == want
    verdict = re.search(r'id="verdict">(.*?)</div>', dom, re.S).group(1)
    assert "the stated 0.1 rad is not below it: it may reach D" in verdict
    # the guarantee: joints whose certified radius is below 0.1 rad somewhere outside D
    short = [k for k, e in s["joints"].items()
             if e["min_certified"] is not None and e["min_certified"] < 0.1]
    assert short and f"NOT covered for {len(short)} element(s)" in verdict


@needs_chromium
def test_box_on_the_page(replayed, tmp_path):
    """The uncertainty box leads the page: the banner and the box table give summary.json's
    outcome counts and smallest certified scale, checked here against margins.parquet's
    per-tick box_outcome and certified_scale columns; the scale over time is plotted."""
    out, s = replayed
    assert s["box"]["stated"]
    head, data = read_table(out / "margins.parquet")
    outcome = data[:, head.index("box_outcome")].astype(int)
    scale = data[:, head.index("certified_scale")]
    dom, _, _ = render(out / "report.html", tmp_path)
    p = parse(dom)
    for code, name in enumerate(("certified", "not_certified", "unsafe")):
        assert int(p.row(id=f"box-{name}")[1][1]) == int((outcome == code).sum())
    assert number(p.row(id="box-scale")[1][1]) == pytest.approx(np.nanmin(scale), rel=1e-3)
    verdict = re.search(r'id="verdict">(.*?)</div>', dom, re.S).group(1)
    assert "Uncertainty box (every stated error at once)" in verdict
    assert verdict.index("Uncertainty box") < verdict.index("first-order estimate")
    assert "box_scale.png" in s["files"] and 'id="plot-box_scale"' in dom
    assert dom.count("witness") >= 1 and dom.count("scale") >= 3


def test_paper_comparison_for_pr2(replayed):
    out, s = replayed
    p = parse((out / "report.html").read_text(encoding="utf-8"))
    rows = {cells[0][1]: cells for a, cells in p.rows if len(cells) == 3}
    joint = rows["joint bottleneck"]
    assert "0.085 rad" in joint[1][1] and "l_elbow_flex_joint" in joint[1][1]
    assert f"{s['bottleneck_joint']['margin']:.4g} rad" in joint[2][1]
    assert "0.1 rad enters" in rows["joint offset beyond the bound"][1][1]
    geo = rows["geometry error between the 3rd and 4th link (after l_upper_arm_roll_joint)"]
    assert "7.4 cm" in geo[1][1] and "10 cm enters" in geo[1][1]
    tz = s["virtual_joints"]["l_upper_arm_roll_joint/tz"]["min_margin"]
    assert f"tz {tz:.4g} m" in geo[2][1]
    assert "little effect" in rows["error between the 6th and 7th link (after "
                                   "l_wrist_flex_joint)"][1][1]


@needs_chromium
def test_validate_report(validated, tmp_path):
    """validate's page: every plot, the exact margin of each bottleneck from summary.json, and
    the paper's literal offsets (theta4 +-0.1 rad) checked here with the core's lambda_min."""
    out, s = validated
    assert "report.html" in s["files"]
    pngs = [f for f in s["files"] if f.endswith(".png")]
    assert set(pngs) == {"offsets_joint.png", "offsets_geometry.png", "exact_ratio.png",
                         "bottleneck_margins.png", "box_scale.png"}
    dom, probe, shot = render(out / "report.html", tmp_path)
    check_images(probe, {f: png_size(out / f) for f in pngs})
    check_screenshot(shot)
    p = parse(dom)
    for key, step in (("joint", "joint_bottleneck_step"), ("virtual", "virtual_bottleneck_step")):
        b = s["bottleneck_joint" if key == "joint" else "bottleneck_virtual_joint"]
        cells = p.row(id=f"bottleneck-{key}")
        assert cells[1][1] == b["name"]
        assert number(field_cell(cells, "margin")) == pytest.approx(b["margin"], rel=1e-3)
        ex = next(r for r in s["exact_at_bottlenecks"][step]["joints"]
                  + s["exact_at_bottlenecks"][step]["virtual_joints"] if r["name"] == b["name"])
        assert number(field_cell(cells, "exact_at_step")) == pytest.approx(ex["exact"], rel=1e-3)
    n = s["box"]["outcome_counts"]
    for name in ("certified", "not_certified", "unsafe"):
        assert int(p.row(id=f"box-{name}")[1][1]) == n[name]
    assert p.row(id="summary-ticks")[1][1] == str(s["ticks"])

    # the paper's offset of 0.1 rad on the 4th joint, both ways: Pinocchio's lambda_min of the
    # ticks decoded with rosbags
    ticks, _ = rosbags_ticks(Path(s["trajectory"]["bag"]))
    arm = PinArm(pr2_arm_text(), BASE, TIP, PR2_JOINTS)
    rows = {cells[0][1]: cells for a, cells in p.rows if len(cells) == 3}
    text = rows["joint offset beyond the bound"][2][1]
    for d in (0.1, -0.1):
        q = np.array([t[2] for t in ticks])
        q[:, 3] += d
        lam = np.array([pin_lambda_min(arm, x, "spatial", list(range(6))) for x in q])
        inside = int((lam < s["lambda_0"]).sum())
        line = next(x for x in text.split("\n") if f"{d:+g} rad" in x)
        assert (f"ENTERS D ({inside} ticks" in line) if inside else ("stays outside" in line)
        assert f"min λmin {lam.min():.4g}" in line


def test_validate_progress_bar(tmp_path, capsys):
    bag = write_bag(tmp_path / "bag", n=40, specials=False)
    assert main(["validate", bag, "--out", tmp_path / "out", "--exact-steps", "3", "--no-plots",
                 "--locations", "none", "--progress"]) == 0
    err = capsys.readouterr().err
    assert "validate: exact margins [" in err and "3/3 steps" in err


@needs_chromium
def test_non_pr2_bag_with_singular_ticks(six_bag, tmp_path):
    """A 6-joint arm that enters D: the verdict says so with summary.json's count, no paper
    section, every plot embedded, joints named in full."""
    out = tmp_path / "out"
    assert main(["replay", six_bag, "--out", out, "--base", "b", "--tip", "tip",
                 "--plot-location", "j2", "--plot-location", "j4"]) == 0
    s = json.loads((out / "summary.json").read_text())
    n = s["lambda_min"]["singular_ticks"]
    assert 0 < n < s["ticks"]
    dom, probe, shot = render(out / "report.html", tmp_path / "r")
    pngs = [f for f in s["files"] if f.endswith(".png")]
    assert {"geometry_j2.png", "geometry_j4.png"} <= set(pngs)
    check_images(probe, {f: png_size(out / f) for f in pngs})
    check_screenshot(shot)
    verdict = re.search(r'id="verdict">(.*?)</div>', dom, re.S).group(1)
    assert f"ENTERS the singular region D in {n} of {s['ticks']} ticks" in verdict
    assert 'id="paper"' not in dom
    p = parse(dom)
    assert p.row(id="summary-robot")[1][1] == "six"

    # the intervals inside D and the closest approach outside, from margins.parquet here
    head, data = read_table(out / "margins.parquet")
    t, lam = data[:, head.index("t")], data[:, head.index("lambda_min")]
    inside = lam < s["lambda_0"]
    edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(int), [0]])))
    spans = list(zip(edges[::2], edges[1::2]))
    assert spans and len(spans) == len([a for a, _ in p.rows if "data-interval" in a])
    for k, (a, b) in enumerate(spans):
        cells = p.row(**{"data-interval": str(k)})
        assert number(cells[1][1]) == pytest.approx(t[a], abs=0.006)
        assert number(cells[2][1]) == pytest.approx(t[b - 1], abs=0.006)
        assert int(cells[4][1]) == b - a
        assert number(cells[5][1]) == pytest.approx(lam[a:b].min(), rel=1e-3)
    ramp = inside.copy()  # the ticks falling monotonically into D or rising out of it
    for a, b in spans:
        k = a - 1
        while k >= 0 and not inside[k]:
            ramp[k] = True
            if k == 0 or lam[k - 1] <= lam[k]:
                break
            k -= 1
        k = b
        while k < len(lam) and not inside[k]:
            ramp[k] = True
            if k + 1 == len(lam) or lam[k + 1] <= lam[k]:
                break
            k += 1
    near = int(np.argmin(np.where(ramp, np.inf, lam)))
    assert f"Closest approach outside D (not counting the way into and out of it): λmin " \
           f"{lam[near]:.4g} at t = {t[near]:.2f} s" in verdict
    # and it is not the tick next to D's boundary, where summary.json's minima are
    assert lam[near] > 2 * s["lambda_0"]


@needs_chromium
def test_bag_strings_are_escaped(tmp_path):
    """A URDF whose robot and joint names are markup: the page shows them as text, the browser
    builds no element from them, and every image is still one of ours."""
    evil_robot = '<script>document.title="pwned"</script>&'
    evil_joint = 'j3<img src=x onerror=alert(1)>$\\'
    names = ["j1", "j2", evil_joint, "j4", "j5", "j6"]
    urdf = serial_urdf(SIX, name="six").replace(
        '<robot name="six">', '<robot name="&lt;script&gt;document.title=&quot;pwned&quot;'
                              '&lt;/script&gt;&amp;">')
    urdf = urdf.replace('name="j3"', 'name="j3&lt;img src=x onerror=alert(1)&gt;$\\"')
    bag = write_bag(tmp_path / "bag", n=120, urdf=urdf, specials=False, names=names, qfun=six_q)
    out = tmp_path / "out"
    assert main(["replay", bag, "--out", out, "--base", "b", "--tip", "tip",
                 "--plot-location", evil_joint]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["robot"] == evil_robot
    dom, probe, _ = render(out / "report.html", tmp_path / "r")
    pngs = [f for f in s["files"] if f.endswith(".png")]
    check_images(probe, {f: png_size(out / f) for f in pngs})
    p = parse(dom)
    assert p.row(id="summary-robot")[1][1] == evil_robot
    assert p.row(**{"data-element": evil_joint})[0][1] == evil_joint
    assert not [a for t, a in p.tags if t == "img" and a.get("src") == "x"]
    assert [t for t, _ in p.tags].count("script") == 1  # the probe only
    assert "<title>pwned</title>" not in dom


@needs_chromium
def test_no_plots_still_writes_the_page(six_bag, tmp_path):
    out = tmp_path / "out"
    assert main(["replay", six_bag, "--out", out, "--base", "b", "--tip", "tip",
                 "--no-plots"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["files"] == ["margins.parquet", "summary.json", "report.html"]
    dom, probe, _ = render(out / "report.html", tmp_path / "r")
    check_images(probe, {})
    assert 'id="no-plots"' in dom


def test_a_field_added_to_the_schema_gets_its_columns(tmp_path):
    """A MarginModel with one more summarised element field (twice the margin, in the element's
    unit): the page has its column for every element, with twice the margin column's value,
    and the derived λmin unit text follows the schema's."""
    import argparse

    from singularity_monitor.commands.common import build_model
    from singularity_monitor.core import schema as S
    from singularity_monitor.offline.replay import replay

    extra = S.OutputField("double_margin", S.Scope.ELEMENT, "twice the first-order margin",
                          "{unit}", lambda raw: 2 * raw.margin, label="2γ", summary=True)
    ns = argparse.Namespace(urdf=None, base=None, tip=None, lambda0=None, reference="spatial",
                            rows="full", locations="l_elbow_flex_joint")

    def factory(_urdf, _recorded=None):
        return replace(build_model(ns), fields=S.FIELDS + (extra,))

    bag = write_bag(tmp_path / "bag", n=60, specials=False)
    replay(bag, tmp_path / "out", factory, urdf_given=True, plots=False)
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    p = parse((tmp_path / "out" / "report.html").read_text(encoding="utf-8"))
    for group in ("joints", "virtual_joints"):
        for key, entry in s[group].items():
            cells = p.row(**{"data-element": key})
            m, d = number(field_cell(cells, "margin")), number(field_cell(cells, "double_margin"))
            assert d == pytest.approx(2 * m, rel=2e-3)
            want = entry["min_double_margin"]
            assert d == pytest.approx(math.inf if want is None else want, rel=1e-3)
    text = (tmp_path / "out" / "report.html").read_text(encoding="utf-8")
    assert "smallest 2γ (outside D)" in text


def test_plot_labels_come_from_the_schema():
    """λmin's unit text is the schema's unit with what it means for the rows; the first-order
    margin is always called a first-order estimate; long names wrap without losing a
    character; '$' in a name cannot start matplotlib mathtext."""
    import argparse

    from singularity_monitor.commands.common import build_model
    from singularity_monitor.core.schema import field
    from singularity_monitor.offline import plots as P

    ns = argparse.Namespace(urdf=None, base=None, tip=None, lambda0=None, reference="spatial",
                            rows="full", locations="none")
    model = build_model(ns)
    unit = P.lambda_unit(model)
    assert unit.startswith(field("lambda_min").unit.replace("J^T", "Jᵀ"))
    assert "m²/rad²" in unit
    assert "first-order estimate" in P.field_label(field("margin"))
    name = "l_a_very_long_joint_name_of_some_vendor_arm_joint/tz"
    assert P.wrap_name(name).replace("\n", "") == name
    assert "\\$" in P.wrap_name("j$1")


@needs_chromium
def test_tables_reflow_on_a_narrow_screen(validated, tmp_path):
    """At 500 px (a phone; headless Chromium's narrowest window) no table is wider than the
    window and the page does not scroll sideways: each row of a wide table becomes a block
    of labelled lines. At 1280 px the same tables are laid out as tables (wider than
    500 px), so the check is not vacuous."""
    out, _ = validated
    _, wide, _ = render(out / "report.html", tmp_path / "wide")
    assert wide["widest"] > 500
    dom, narrow, shot = render(out / "report.html", tmp_path / "narrow", width=500)
    assert narrow["innerWidth"] == 500
    assert narrow["widest"] <= 500, narrow["widest"]
    assert narrow["scrollWidth"] <= 500, narrow["scrollWidth"]
    check_screenshot(shot, width=500)
    assert 'data-label="element"' in dom


def test_footer_has_the_one_version(replayed):
    """The version on the page is package.xml's (the one place it is written)."""
    out, _ = replayed
    xml = (Path(__file__).resolve().parent.parent / "package.xml").read_text()
    version = re.search(r"<version>([^<]+)</version>", xml).group(1)
    text = (out / "report.html").read_text(encoding="utf-8")
    footer = re.search(r"<footer>(.*?)</footer>", text, re.S).group(1)
    assert f"singularity_monitor {version} (replay)" in footer


@needs_chromium
def test_exact_margins_on_the_replay_plot_and_page(six_bag, tmp_path):
    """replay --exact: joint_margins.png draws the exact series too (it differs from the
    plot without it), and the bottleneck table has the exact margin, equal to the smallest
    exact/<joint> of margins.parquet over the ticks away from D."""
    runs = {}
    for flag in ((), ("--exact",)):
        out = tmp_path / ("exact" if flag else "plain")
        assert main(["replay", six_bag, "--out", out, "--base", "b", "--tip", "tip",
                     "--locations", "none", *flag]) == 0
        runs[bool(flag)] = out
    assert (runs[True] / "joint_margins.png").read_bytes() != \
        (runs[False] / "joint_margins.png").read_bytes()
    dom, probe, _ = render(runs[True] / "report.html", tmp_path / "r")
    cells = parse(dom).row(id="bottleneck-joint")
    name = cells[1][1]
    head, data = read_table(runs[True] / "margins.parquet")
    col = data[:, head.index(f"exact/{name}")]
    assert number(field_cell(cells, "exact")) >= col[np.isfinite(col) & (col > 0)].min()
    assert 'data-field="exact"' not in (runs[False] / "report.html").read_text()


@needs_chromium
def test_fleet_report_leads_with_the_box_and_escapes(six_bag, tmp_path):
    """fleet_report.html from the rows of a real replay's summary.json, one under a hostile
    bag name, and a failed bag with a hostile error: the names are text, the box outcome per
    bag is summary.json's, the page renders and reflows like report.html."""
    from singularity_monitor.offline.fleet.report import write_report
    from singularity_monitor.offline.fleet.summary import error_row, summary_row

    out = tmp_path / "out"
    assert main(["replay", six_bag, "--out", out, "--base", "b", "--tip", "tip",
                 "--joint-uncertainty", "0.01", "--no-plots"]) == 0
    s = json.loads((out / "summary.json").read_text())
    evil = '<script>alert(1)</script>"&.mcap'
    rows = [summary_row(s, "good"), summary_row({**s, "bag": evil}, "evil"),
            error_row("<img src=x onerror=alert(2)>.mcap", "bad", "not an MCAP file <b>")]
    fleet = tmp_path / "fleet"
    fleet.mkdir()
    write_report(fleet, rows, None, {"computed": 2}, np.logspace(-8, 1, 91))
    page = fleet / "fleet_report.html"
    dom, probe, shot = render(page, tmp_path / "r")
    assert probe["ready"] == "complete" and shot.is_file()
    p = parse(dom)
    assert [t for t, _ in p.tags].count("script") == 1  # the probe only
    assert not [a for t, a in p.tags if t == "img" and a.get("src") == "x"]
    assert p.row(**{"data-bag": evil})[1][1] == evil
    n = s["box"]["outcome_counts"]
    box = field_cell(p.row(**{"data-bag": s["bag"]}), "box")
    assert box.endswith(f"{n['certified']:,} / {n['not_certified']:,} / {n['unsafe']:,}")
    header = dom.split('id="bags"')[1].split("</thead>")[0]
    assert header.index("uncertainty box") < header.index("the paper's bottleneck joint")
    assert "not an MCAP file &lt;b&gt;" in page.read_text(encoding="utf-8")
    _, narrow, _ = render(page, tmp_path / "n", width=500)
    assert narrow["widest"] <= 500 and narrow["scrollWidth"] <= 500
