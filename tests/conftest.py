import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("GESTURE_SHARED_DIR", REPO.parent / "shared"))
SHARED_DATA = SHARED / "data"
FIXTURES = Path(__file__).resolve().parent / "fixtures"

# live_server / server_factory (the real service on 127.0.0.1), one session-wide instance for all modules;
# use the fixtures by name, don't import them (an import makes a second, per-module server)
pytest_plugins = ["service_fixtures"]


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real recordings in ../shared/data; tests that need them skip where a clone has none."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"needs the real recordings in {SHARED_DATA} (not part of a fresh clone)")
    return SHARED_DATA


def make_avi(src: Path, dest: Path) -> Path:
    """An MPEG-4 part 2 AVI of a fixture video (what an old camera or a screen recorder writes, and
    what no browser plays), made with PyAV's bundled FFmpeg."""
    import av

    with av.open(str(src)) as inp, av.open(str(dest), "w") as out:
        vin = inp.streams.video[0]
        vout = out.add_stream("mpeg4", rate=vin.average_rate)
        vout.width, vout.height, vout.pix_fmt = vin.codec_context.width, vin.codec_context.height, "yuv420p"
        for frame in inp.decode(vin):
            for packet in vout.encode(frame.reformat(format="yuv420p")):
                out.mux(packet)
        for packet in vout.encode():
            out.mux(packet)
    return dest
