"""The Dockerfile, read the way docker would (docker itself cannot run here): every file it copies
exists and is not excluded by .dockerignore, the package it installs is the one pyproject defines,
the variants select their bases, and the health check hits a route the app really serves."""
from __future__ import annotations

import fnmatch
import re
import tomllib

from conftest import REPO

DOCKERFILE = REPO / "Dockerfile"


def _instructions() -> list[tuple[str, str]]:
    text = DOCKERFILE.read_text(encoding="utf-8")
    text = re.sub(r"\\\n", " ", text)  # line continuations
    out = []
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        word, _, rest = line.partition(" ")
        out.append((word.upper(), rest.strip()))
    return out


def _ignored(path: str) -> bool:
    patterns = [p.strip() for p in (REPO / ".dockerignore").read_text().splitlines()
                if p.strip() and not p.startswith("#")]
    return any(fnmatch.fnmatch(path, p) or path.split("/")[0] == p for p in patterns)


def test_variants_select_their_base_and_onnxruntime():
    ins = _instructions()
    args: dict = {}
    for w, r in ins:  # the first declaration of each (the global ones, before the first FROM)
        if w == "ARG":
            args.setdefault(r.split("=", 1)[0], r.split("=", 1)[1] if "=" in r else None)
    assert args["VARIANT"] == "cpu"
    froms = [r for w, r in ins if w == "FROM"]
    stages = {f.split(" AS ")[1].strip(): f.split(" AS ")[0].strip() for f in froms if " AS " in f}
    assert stages == {"base-cpu": "${CPU_BASE}", "base-cuda": "${CUDA_BASE}", "base-jetson": "${JETSON_BASE}"}
    assert froms[-1] == "base-${VARIANT}"
    assert args["CPU_BASE"].startswith("python:3.")
    assert args["CUDA_BASE"].startswith("nvidia/cuda:") and "cudnn" in args["CUDA_BASE"]
    assert args["JETSON_BASE"].startswith("nvcr.io/nvidia/l4t-")
    # the GPU variants swap the CPU wheel for the one the gpu extra names
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    gpu = pyproject["project"]["optional-dependencies"]["gpu"][0]
    envs = [r for w, r in ins if w == "ENV" and "ONNXRUNTIME_PACKAGE" in r]
    assert len(envs) == 3 and sum(gpu.split(">")[0] in e for e in envs) == 2
    run = " ".join(r for w, r in ins if w == "RUN")
    assert "pip uninstall -y onnxruntime" in run and "get_available_providers" in run


def test_copies_exist_and_are_not_docker_ignored():
    ins = _instructions()
    copied = []
    for word, rest in ins:
        if word == "COPY":
            *sources, _dest = rest.split()
            copied += sources
    assert copied
    for src in copied:
        assert (REPO / src).exists(), f"COPY {src}: no such file in the repo"
        assert not _ignored(src), f"COPY {src}: excluded by .dockerignore"
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    needed = {"pyproject.toml", pyproject["project"]["readme"]}
    needed |= {inc.rstrip("*") for inc in pyproject["tool"]["setuptools"]["packages"]["find"]["include"]}
    needed |= {"static"}  # the dashboard, served from beside the code (editable install)
    assert needed <= set(copied), needed - set(copied)
    for heavy in (".venv", ".git", "tests", "out", "data"):
        assert _ignored(heavy)


def test_runs_as_non_root_with_data_volume_and_health_check():
    ins = _instructions()
    last_from = max(i for i, (w, _) in enumerate(ins) if w == "FROM")
    final = ins[last_from:]
    users = [r for w, r in final if w == "USER"]
    assert users and users[-1] not in ("root", "0")
    env = " ".join(r for w, r in final if w == "ENV")
    data_dir = re.search(r"GESTURE_DATA_DIR=(\S+)", env).group(1)
    volumes = " ".join(r for w, r in final if w == "VOLUME")
    assert data_dir in volumes
    assert "GESTURE_HOST=0.0.0.0" in env  # reachable from outside the container (needs a token)
    health = [r for w, r in final if w == "HEALTHCHECK"]
    assert len(health) == 1 and "/healthz" in health[0]
    cmd = [r for w, r in final if w == "CMD"][-1]
    script = next(iter(tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]))
    assert cmd == f'["{script}", "serve"]'
    # the health check's route is one the app serves
    from gesturelets.app.main import create_app
    from gesturelets.app.settings import Settings
    assert "/healthz" in create_app(Settings(_env_file=None)).openapi()["paths"]


def test_user_documentation_needs_nothing_outside_the_clone():
    """A user's clone has no ../shared (only the tests' real recordings live there, and those tests skip):
    the README and docs/ send a reader to no document outside the repository."""
    repo = REPO
    for doc in [repo / "README.md", *sorted((repo / "docs").glob("*.md"))]:
        text = doc.read_text(encoding="utf-8")
        assert "DESIGN.md" not in text, doc.name
        for ref in re.findall(r"`(docs/[\w.-]+\.md)`", text):
            assert (repo / ref).is_file(), (doc.name, ref)


def test_the_readme_names_the_settings_a_streaming_client_meets():
    from gesturelets.app.settings import Settings

    text = (REPO / "README.md").read_text(encoding="utf-8")
    for name in ("api_token", "ws_max_message_bytes", "max_frame_pixels", "stream_workers"):
        assert name in Settings.model_fields, name   # a renamed setting fails here, not silently in the README
        assert f"`GESTURE_{name.upper()}`" in text, name
    assert "`GESTURE_INTRA_OP_THREADS`" in text
