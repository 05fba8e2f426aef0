"""The documentation is checked like code: the site builds with warnings as errors, its front page
and a study's report.html render in headless Chromium with every image loaded (and the screenshot
is not blank), the CLI reference lists every `vibro` command and option, and the reference pages
name every column and summary key the code writes.

The site is built once per session into a temporary folder (or, when $VIBRO_DOCS_HTML names a
build made with -W, as .ci/run does, that build is copied and used). The study for report.html is
the smallest one that has every part of a report: one packing, two frequencies, 0.3 s runs.
"""
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from html import unescape
from html.parser import HTMLParser
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
need_chromium = pytest.mark.skipif(CHROMIUM is None,
                                   reason="needs Debian's chromium: apt-get install -y chromium")

TINY = """
name = "tiny"
engine = "incore"
seeds = [0]
min_periods = 1
min_duration = 0.3
[base]
fmax = 2.0e4
[[sweep]]
name = "nu"
parameter = "nu"
values = [5.0, 10.0]
"""

# ------------------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="session")
def site(tmp_path_factory):
    """The built HTML site (index.html and the rest)."""
    pytest.importorskip("sphinx", reason="needs the docs extra: pip install -e '.[docs]'")
    pytest.importorskip("myst_parser", reason="needs the docs extra: pip install -e '.[docs]'")
    pytest.importorskip("sphinxarg", reason="needs the docs extra: pip install -e '.[docs]'")
    out = tmp_path_factory.mktemp("site") / "html"
    given = os.environ.get("VIBRO_DOCS_HTML")
    if given and (Path(given) / "index.html").is_file():
        shutil.copytree(given, out)
        return out
    res = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                          str(ROOT / "docs"), str(out)], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-4000:]
    return out


@pytest.fixture(scope="session")
def tiny_study(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    (d / "tiny.toml").write_text(TINY)
    res = subprocess.run([sys.executable, "-m", "studies.cli", "study", str(d / "tiny.toml"),
                          "--jobs", "1", "--quiet", "--out", str(d / "out")],
                         capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-3000:]
    return d / "out"


# ------------------------------------------------------------------------------------ chromium
CHECK = """<script>
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var bad = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); })
                .map(function (i) { return (i.getAttribute('src') || '').slice(0, 80); });
  var pre = document.createElement('pre');
  pre.id = 'vibro-image-check';
  pre.textContent = 'VIBRO-CHECK' + JSON.stringify({n: imgs.length, bad: bad,
      height: document.body.scrollHeight, text: document.body.innerText.length}) + 'VIBRO-END';
  document.body.appendChild(pre);
});
</script>"""


def chromium(*args, timeout=120):
    profile = tempfile.mkdtemp(prefix="vibro-chromium-")
    try:
        return subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
                               "--disable-quic", "--no-first-run", "--disable-background-networking",
                               "--disable-component-update", "--disable-sync",
                               f"--user-data-dir={profile}", *args],
                              capture_output=True, text=True, timeout=timeout)
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def images_in_browser(page: Path) -> dict:
    """Open `page` in headless Chromium and report its images: {n, bad, height, text}. The page is
    copied beside itself (so its relative links hold) with a script that checks, once loaded,
    that every <img> is complete with a natural width."""
    probe = page.with_name(f"_probe_{page.name}")
    probe.write_text(page.read_text(encoding="utf-8").replace("</body>", CHECK + "</body>"),
                     encoding="utf-8")
    try:
        res = chromium("--virtual-time-budget=10000", "--dump-dom", probe.as_uri())
    finally:
        probe.unlink()
    m = re.search(r'<pre id="vibro-image-check">VIBRO-CHECK(.*?)VIBRO-END</pre>', res.stdout, re.S)
    assert m, f"no check in the DOM Chromium dumped (rc {res.returncode}): {res.stderr[-1500:]}"
    return json.loads(unescape(m.group(1)))


def screenshot_is_a_page(page: Path, png: Path):
    """A 1200 × 1600 screenshot of `page`, which must show a page: dark text on a light ground,
    in many shades (a blank, black or error page has a handful)."""
    from PIL import Image
    res = chromium("--window-size=1200,1600", "--hide-scrollbars", f"--screenshot={png}",
                   page.as_uri())
    assert png.is_file() and png.stat().st_size > 10_000, res.stderr[-1500:]
    img = Image.open(png).convert("L")
    hist = img.histogram()
    total = sum(hist)
    light = sum(hist[200:]) / total
    dark = sum(hist[:100]) / total
    shades = sum(1 for h in hist if h > 0)
    assert 0.5 < light < 0.995 and dark > 0.003 and shades > 40, (light, dark, shades)


# ------------------------------------------------------------------------------------ tests
@need_chromium
def test_the_built_front_page_renders_with_every_image(site, tmp_path):
    index = site / "index.html"
    got = images_in_browser(index)
    assert got["n"] >= 2 and got["bad"] == [], got       # the still and the ν⁻² figure
    assert got["text"] > 1000
    screenshot_is_a_page(index, tmp_path / "index.png")
    for page in ("validation/paper.html", "getting-started/looking.html"):
        got = images_in_browser(site / page)
        assert got["n"] >= 1 and got["bad"] == [], (page, got)


@pytest.mark.slow
@need_chromium
def test_a_study_report_html_renders_with_every_figure(tiny_study, tmp_path):
    page = tiny_study / "report.html"
    html = page.read_text(encoding="utf-8")
    figures = sorted(p.stem for p in (tiny_study / "figures").glob("*.png"))
    assert len(figures) >= 8          # the figures a two-run study can draw
    assert html.count('src="data:image/png;base64,') == len(figures)   # every figure embedded
    assert 'class="missing-figure"' not in html and "figures/" not in re.sub(r"<code>.*?</code>", "", html)
    # the paper-against-ours table is the page's first table
    first_table = html.index("<table>")
    assert html.index('<h2 id="paper-against-ours">') < first_table < html.index('<h2 id="reading-the-numbers">')
    # self-contained: the page alone, moved away from its figures, still shows them all
    alone = tmp_path / "report.html"
    shutil.copyfile(page, alone)
    got = images_in_browser(alone)
    assert got["n"] == len(figures) and got["bad"] == [], got
    screenshot_is_a_page(alone, tmp_path / "report.png")


@pytest.mark.slow
def test_report_html_says_what_report_md_says(tiny_study):
    """The same content: every table row and every heading of report.md is in report.html."""
    from studies.outputs.html import render

    class Text(HTMLParser):
        def __init__(self):
            super().__init__()
            self.parts = []

        def handle_data(self, data):
            self.parts.append(data)
    md = (tiny_study / "report.md").read_text(encoding="utf-8")
    assert (tiny_study / "report.html").read_text(encoding="utf-8") == render(md, tiny_study)
    p = Text()
    p.feed((tiny_study / "report.html").read_text(encoding="utf-8"))
    text = re.sub(r"\s+", " ", "".join(p.parts))
    for line in md.splitlines():
        if line.startswith("## "):
            assert line[3:] in text
        elif line.startswith("| ") and "---" not in line:
            for cell in line.strip("|").split("|"):
                cell = re.sub(r"[`*]", "", cell).strip()
                assert cell in text, cell


def test_a_missing_figure_is_said_not_linked(tmp_path):
    from studies.outputs.html import render
    (tmp_path / "figures").mkdir()
    from PIL import Image
    Image.new("RGB", (4, 3), "white").save(tmp_path / "figures" / "a.png")
    page = render("# T\n\n![a](figures/a.png)\n\n![b](figures/b.png)\n", tmp_path)
    assert page.count("data:image/png;base64,") == 1
    assert 'class="missing-figure">figure not found: figures/b.png' in page
    assert 'src="figures/' not in page


def test_every_command_and_option_is_in_the_cli_reference(site):
    """Each command has its section in the reference, and each of its options (and positional
    arguments) its own entry there, not only a mention in the usage line: an option hidden from
    --help, or a command left out of the page, fails here."""
    import argparse
    from studies.cli import build_parser
    page = (site / "reference" / "cli.html").read_text(encoding="utf-8")
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert sorted(sub.choices) == sorted(["prepare", "run", "study", "bench", "export", "animate",
                                          "show"])
    starts = {name: page.find(f'<section id="vibro-{name}">') for name in sub.choices}
    missing = [name for name, at in starts.items() if at < 0]
    bounds = sorted(at for at in starts.values() if at >= 0) + [len(page)]
    for name, p in sub.choices.items():
        if starts[name] < 0:
            continue
        part = page[starts[name]:bounds[bounds.index(starts[name]) + 1]]
        entries = {e.strip() for k in re.findall(r"<kbd>(.*?)</kbd>", part)
                   for e in unescape(k).split(",")}
        for action in p._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            names = action.option_strings or [action.metavar or action.dest]
            missing += [f"{name} {n}" for n in names if n not in entries]
    assert missing == []


@pytest.mark.slow
def test_the_reference_names_every_column_and_summary_key(site, tiny_study):
    from incore.experiment.recorder import COLUMNS
    from studies.analysis.cycle import PERIOD_COLUMNS
    rundir = (site / "reference" / "run-directory.html").read_text(encoding="utf-8")
    for c in COLUMNS:
        assert f"<code class=\"docutils literal notranslate\"><span class=\"pre\">{c}</span></code>" in rundir, c
    folder = (site / "reference" / "study-folder.html").read_text(encoding="utf-8")
    for c in PERIOD_COLUMNS:
        assert f">{c}</span></code>" in folder, c
    keys = (site / "reference" / "summary-json.html").read_text(encoding="utf-8")
    summary = json.loads((tiny_study / "summary.json").read_text())
    absent = [k for k in summary if f">{k}</span></code>" not in keys]
    assert absent == []
