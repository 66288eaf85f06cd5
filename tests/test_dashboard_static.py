"""The dashboard's files without a browser: every module it imports exists, nothing is fetched from
the network, the vendored library carries its licence, and the generated joint-set table matches
gesturelets/skeletons/joints.py (regenerate with ``python tests/test_dashboard_static.py --write``)."""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
STATIC = REPO / "static"
JOINT_SETS_JS = STATIC / "js" / "joint_sets.js"
HEADER = ("// Generated from gesturelets/skeletons/joints.py (the one place that knows joint orders).\n"
          "// tests/test_dashboard_static.py fails when this copy is out of date; regenerate with\n"
          "//   .venv/bin/python tests/test_dashboard_static.py --write\n")

IMPORT_RE = re.compile(r"""(?:^|\n)\s*(?:import|export)\s[^;]*?from\s+["']([^"']+)["']|import\(\s*["']([^"']+)["']\s*\)""")


def joint_sets_source() -> str:
    from gesturelets.skeletons.joints import JOINT_SETS
    data = {name: js.to_dict() for name, js in JOINT_SETS.items()}
    return HEADER + "export const JOINT_SETS = " + json.dumps(data, separators=(",", ":")) + ";\n"


def test_joint_set_table_matches_recognition_joints():
    assert JOINT_SETS_JS.read_text(encoding="utf-8") == joint_sets_source(), (
        "static/js/joint_sets.js is out of date: run .venv/bin/python tests/test_dashboard_static.py --write")


def _modules():
    return sorted((STATIC / "js").rglob("*.js"))


def test_every_imported_module_exists_and_is_relative():
    assert _modules(), "static/js has no modules"
    for path in _modules():
        text = path.read_text(encoding="utf-8")
        for m in IMPORT_RE.finditer(text):
            spec = m.group(1) or m.group(2)
            assert spec.startswith("./") or spec.startswith("../"), f"{path.name} imports {spec!r}: only relative imports work without a build step"
            target = (path.parent / spec).resolve()
            assert target.is_file(), f"{path.relative_to(REPO)} imports {spec!r}, which does not exist"


def test_index_references_exist_and_nothing_comes_from_the_network():
    index = (STATIC / "index.html").read_text(encoding="utf-8")
    refs = re.findall(r"""(?:src|href)=["']([^"'#][^"']*)["']""", index)
    local = [r for r in refs if not r.startswith("data:")]
    assert "js/app.js" in local and "css/app.css" in local
    for ref in local:
        assert not re.match(r"^[a-z]+:", ref), f"index.html loads {ref} from the network"
        assert (STATIC / ref).is_file(), f"index.html references missing {ref}"
    for path in [*_modules(), STATIC / "css" / "app.css"]:
        text = path.read_text(encoding="utf-8")
        assert not re.search(r"""["'(]https?://(?!www\.w3\.org/)""", text), f"{path.relative_to(REPO)} fetches from the network"


def test_vendored_library_has_licence_and_notice_entry():
    lib = STATIC / "vendor" / "chart.umd.min.js"
    assert lib.is_file() and lib.stat().st_size > 100_000
    assert "Chart.js v4" in lib.read_text(encoding="utf-8")[:200]
    assert "MIT License" in (STATIC / "vendor" / "chart.js.LICENSE.md").read_text(encoding="utf-8")
    assert "static/vendor/chart.umd.min.js" in (REPO / "NOTICE").read_text(encoding="utf-8")


def test_training_form_takes_its_defaults_from_the_server():
    """One set of defaults: the form fills in GET /api/training/defaults (the estimator's, which
    gesturelets train uses) and the paper's from the same answer; it holds no values of its own."""
    text = (STATIC / "js" / "pages" / "training.js").read_text(encoding="utf-8")
    assert '"/api/training/defaults"' in text and "defaults.paper" in text and "defaults.measured" in text
    assert not re.search(r"PAPER_DEFAULTS|alpha:\s*0\.8|codebook_size:\s*2000", text)


def test_pie_colours_are_the_command_lines():
    """The dashboard's Ward pies and ``gesturelets evaluate --plots`` colour each rate alike."""
    from gesturelets.recognition.evaluation import RATE_COLOURS

    text = (STATIC / "js" / "charts.js").read_text(encoding="utf-8")
    js = dict(re.findall(r'\["(\w+)", "[^"]+", "(#[0-9a-f]{6})"\]', text))
    assert js == RATE_COLOURS


if __name__ == "__main__":
    if sys.argv[1:] == ["--write"]:
        JOINT_SETS_JS.write_text(joint_sets_source(), encoding="utf-8")
        print(f"wrote {JOINT_SETS_JS.relative_to(REPO)}")
    else:
        print(__doc__)
