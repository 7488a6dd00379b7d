"""Record one demo episode, serve it in Rerun's web viewer on loopback and photograph the page
in a real browser (headless Chromium through Playwright).

Needs the ``view`` extra, Playwright (``pip install playwright``; no browser download) and a
Chromium (Debian: ``apt-get install chromium``). Chromium renders with its software
rasteriser (SwiftShader), so the viewer takes a minute or more
(on a busy machine) to compile, load and draw.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import http.server
import logging
import tempfile
import threading
import time
from pathlib import Path
from urllib.parse import quote

from craneassist.argtypes import (
    HelpFormatter,
    description,
    existing_file,
    nonnegative_int,
    positive_float,
)
from craneassist.errors import InvalidInput

log = logging.getLogger(__name__)

CHROMIUM = "/usr/bin/chromium"
#: the last ticks of a recorded demo that the viewer's playback loops over
LOOP_TICKS = 20
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
]


def record_demo(
    path: Path, policy: str = "scripted", pile: int = 0, difficulty: float = 1.0, zones=None
) -> dict:
    """One episode of ``policy`` on evaluation pile ``pile`` recorded to ``path`` (.rrd),
    its layout looping playback over the last :data:`LOOP_TICKS` ticks (the grasp);
    returns the episode's record (:func:`craneassist.rollout.run_episode`)."""
    from craneassist.policies import load
    from craneassist.rollout import EpisodeSpec, run_episode
    from craneassist.sim.config import EnvConfig
    from craneassist.sim.env import make_env
    from craneassist.view.recorder import EpisodeRecorder
    from craneassist.view.scene import blueprint

    pol = load(policy)
    env = make_env(EnvConfig(pile_library="eval", difficulty=difficulty))
    spec = EpisodeSpec(episode=pile, pile_seed=pile, n_logs=None, difficulty=difficulty, pile=pile)
    try:
        with EpisodeRecorder(path, zones=zones, recording_name=f"{policy} on pile {pile}") as view:
            record = run_episode(view.wrap(env), pol, spec)
            last = view.tick - 1
            view.rec.send_blueprint(
                blueprint(*view.eye, time_selection=(max(0, last - LOOP_TICKS), last))
            )
    finally:
        env.close()
    return record


class _CorsFiles(http.server.SimpleHTTPRequestHandler):
    """Files of one folder, readable by the viewer's page on another port."""

    def end_headers(self) -> None:
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def log_message(self, format, *args) -> None:  # noqa: A002 - the base class's name
        log.debug(format, *args)


@contextlib.contextmanager
def serve_file(path: Path):
    """Serve ``path`` over HTTP on 127.0.0.1 (any free port); yields its URL."""
    handler = functools.partial(_CorsFiles, directory=str(path.parent))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_port}/{quote(path.name)}"
    finally:
        server.shutdown()
        server.server_close()


def screenshot(
    rrd: Path,
    out: Path,
    wait: float = 90.0,
    size: tuple[int, int] = (1600, 900),
    chromium: str = CHROMIUM,
) -> Path:
    """Open ``rrd`` in Rerun's web viewer (both served on loopback) in Chromium, wait
    ``wait`` [s] for it to load and render, and write a PNG screenshot to ``out``.

    The viewer reads the file whole over HTTP (faster than streaming it through the gRPC
    proxy) and then plays it; a recording whose layout loops over its last ticks
    (:func:`record_demo`) shows those once loaded.
    """
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        raise InvalidInput("the screenshot needs Playwright: pip install playwright") from exc
    if not Path(chromium).is_file():
        raise InvalidInput(f"no Chromium at {chromium}: apt-get install chromium")
    from craneassist.view.sink import WebViewer

    rrd = Path(rrd).resolve()
    if not rrd.is_file():
        raise InvalidInput(f"recording not found: {rrd}")
    out.parent.mkdir(parents=True, exist_ok=True)
    with (
        serve_file(rrd) as file_url,
        WebViewer(web_port=0, grpc_port=0) as viewer,
        sync_playwright() as pw,
    ):
        url = f"http://127.0.0.1:{viewer.web_port}/?url={quote(file_url, safe='')}"
        browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": size[0], "height": size[1]})
            page.goto(url)
            log.info("waiting %.0f s for the viewer at %s to render", wait, url)
            time.sleep(wait)
            page.screenshot(path=str(out))
        finally:
            browser.close()
    return out


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, default=Path("docs/img/view_demo.png"), help="where the PNG goes"
    )
    parser.add_argument(
        "--rrd", type=Path, default=None, help="keep the recording here (default: a temporary file)"
    )
    parser.add_argument("--policy", default="scripted", help="policy of the recorded episode")
    parser.add_argument("--pile", type=nonnegative_int, default=0, help="evaluation pile index")
    parser.add_argument(
        "--zones", type=existing_file, default=None, help="geo-fence zone file to draw"
    )
    parser.add_argument(
        "--wait",
        type=positive_float,
        default=90.0,
        help="seconds to let the viewer render before the screenshot",
    )


def run(args: argparse.Namespace) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        rrd = args.rrd or Path(tmp) / "demo.rrd"
        record = record_demo(rrd, args.policy, args.pile, zones=args.zones)
        print(f"recorded {record['steps']} steps of {args.policy!r} on pile {args.pile} to {rrd}")
        screenshot(rrd, args.out, wait=args.wait)
    print(f"screenshot: {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m craneassist.view.screenshot",
        description=description(__doc__),
        formatter_class=HelpFormatter,
    )
    configure(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    raise SystemExit(main())
