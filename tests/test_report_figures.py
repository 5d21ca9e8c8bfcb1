"""The report's figures on a tiny real run (Overcooked, seconds): every figure the matrix
lists is linked from the Markdown as a committed-size file and inlined in the HTML, the
per-transition table sits beside the heatmap, and a real headless Chromium renders the page
with every image, at a wide and a narrow window."""

from __future__ import annotations

import base64
import html
import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

from regime.cli import app
from regime.core.registry import load_registry
from regime.core.store import Store
from regime.core.tables import format_value
from regime.plugins.paper.paper import load_paper

MATRIX = """\
name: paper-main
seeds: [0]
episodes_per_seed: 3
horizon: 60
switch_window: [20, 30]
traces: {episodes: 2}
openloop: {episodes: 3}
domains:
  - {name: overcooked, protocol: v1, options: {layout: cramped_room}}
detectors:
  - name: no-detect
  - {name: oracle, params: {delay: 1}}
figures: [teaser, heatmap, dynamics, operating]
"""
DRAWN = ("heatmap", "dynamics", "operating")  # teaser: Overcooked stores no collisions
MAX_FIGURE_BYTES = 100_000


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("figures")
    (root / "m.yaml").write_text(MATRIX)
    result = invoke("run", root / "m.yaml", "--db", root / "r.db")
    assert result.exit_code == 0, result.output
    result = invoke("report", "--db", root / "r.db", "--out", root / "R.md", "--html",
                    root / "R.html")
    assert result.exit_code == 0, result.output
    return root


def test_every_listed_figure_is_linked_inlined_and_small(report):
    md, page = (report / "R.md").read_text(), (report / "R.html").read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert sorted(Path(link).stem for link in links) == sorted(DRAWN)
    for link in links:
        path = report / link
        assert path.suffix == ".svg" and 0 < path.stat().st_size < MAX_FIGURE_BYTES
        uri = f"data:image/svg+xml;base64,{base64.b64encode(path.read_bytes()).decode()}"
        assert f'<img src="{uri}"' in page
    assert page.count("<img ") == len(links)
    assert "paper: fig:heatmap (Detection reliability heatmap" in md
    assert "paper: fig:dynamics" in md and "`regime plot operating --matrix paper-main" in md
    assert re.search(r"Figure teaser of paper-main .*not available \(no post-switch", md)
    without = re.sub(r'src="data:[^"]+"', "", page)
    for external in ("<script", "src=", "href=", "http"):
        assert external not in without


def test_figures_sit_beside_their_tables(report):
    md = (report / "R.md").read_text()
    sections = {name: md.index(f"/paper-main/{name}.svg") for name in DRAWN}
    assert md.index("Figure fig:dynamics") < sections["dynamics"] < \
        md.index("## Detection per transition") < sections["heatmap"] < \
        md.index("## Beyond the paper: threshold-free detection") < sections["operating"]


def test_per_transition_detection_is_a_table_with_the_heatmaps_numbers(report):
    md = (report / "R.md").read_text()
    part = md[md.index("## Detection per transition"):md.index("## Beyond the paper")]
    assert "`regime table --table transitions --matrix paper-main --tolerance 3`" in part
    table = load_registry().get("table", "transitions")(
        Store.open(report / "r.db", create=False).db, tolerance=3, matrix="paper-main")
    assert [r["Method"] for r in table.rows] == ["oracle"]  # no-detect never alarms
    (row,) = table.rows
    line = next(ln for ln in part.splitlines() if ln.startswith("| oracle |"))
    for column in table.columns[1:]:
        assert format_value(row[column.name], column) in line
    assert row["Mean"] == 100.0  # the Oracle (delay 1) detects every switch within ±3


def test_the_papers_figure_labels_are_in_its_tex():
    tex = Path(__file__).resolve().parents[2] / "shared" / "paper" / "ua-tom-belief-dynamics.tex"
    if not tex.exists():
        pytest.skip(f"the paper's .tex is not here ({tex})")
    text = tex.read_text()
    for plot in load_paper().plots.values():
        for figure in plot.paper.values():
            assert f"\\label{{{figure.label}}}" in text


def test_report_open_opens_the_html(report, monkeypatch):
    import webbrowser

    opened = []
    monkeypatch.setattr(webbrowser, "open", opened.append)
    result = invoke("report", "--db", report / "r.db", "--out", report / "O.md", "--html",
                    report / "O.html", "--figures", report / "other", "--open")
    assert result.exit_code == 0, result.output
    assert opened == [(report / "O.html").resolve().as_uri()]
    assert "(other/paper-main/heatmap.svg)" in (report / "O.md").read_text()
    assert (report / "other" / "paper-main" / "heatmap.svg").exists()


# ----------------------------------------------------------------------------- browser

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
PROBE = """<script>
window.__errors = [];
addEventListener('error', e => __errors.push(e.message || 'cannot load ' + e.target.tagName),
                 true);
const consoleError = console.error;
console.error = (...a) => { __errors.push(a.join(' ')); consoleError(...a); };
addEventListener('load', () => {
  const root = document.documentElement, imgs = [...document.images];
  const pre = document.createElement('pre');
  pre.id = 'probe';
  pre.textContent = JSON.stringify({images: imgs.length,
    broken: imgs.filter(i => !i.complete || i.naturalWidth === 0).length,
    overflow: root.scrollWidth > root.clientWidth,
    wider: imgs.filter(i => i.getBoundingClientRect().right > root.clientWidth).length,
    errors: __errors});
  document.body.appendChild(pre);
});
</script>"""


def chromium(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
                           "--hide-scrollbars", *args], capture_output=True, text=True,
                          timeout=120, check=False)


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH (scripts/setup.sh installs "
                                             "Debian's chromium)")
@pytest.mark.parametrize("width", [1280, 390])
def test_a_real_browser_renders_every_figure(report, tmp_path, width):
    from PIL import Image, ImageStat

    page = (report / "R.html").read_text()
    probed = tmp_path / "probed.html"
    probed.write_text(page.replace("<head>", "<head>\n" + PROBE, 1))
    dom = chromium(f"--window-size={width},2000", "--virtual-time-budget=5000", "--dump-dom",
                   probed.as_uri())
    found = re.search(r'<pre id="probe">(.*?)</pre>', dom.stdout)
    assert found, dom.stderr[-2000:]
    probe = json.loads(html.unescape(found.group(1)))
    assert probe == {"images": len(DRAWN), "broken": 0, "overflow": False, "wider": 0,
                     "errors": []}
    shot = tmp_path / "shot.png"
    chromium(f"--window-size={width},3000", f"--screenshot={shot}", (report / "R.html").as_uri())
    with Image.open(shot) as image:
        assert image.size == (width, 3000)
        grey = image.convert("L")
        assert ImageStat.Stat(grey).stddev[0] > 20  # text and tables, not a blank page
        assert sum(grey.histogram()[:128]) > 0.005 * width * 3000  # dark ink is drawn
