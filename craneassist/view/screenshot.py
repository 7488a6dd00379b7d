"""Record one demo episode, serve it in Rerun's web viewer on loopback and photograph the page
in a real browser (headless Chromium through Playwright).

Needs the ``view`` extra, Playwright (``pip install playwright``; no browser download) and a
Chromium (Debian: ``apt-get install chromium``). Chromium renders with its software
rasteriser (SwiftShader), so the viewer takes about 45 s to compile and draw.
"""

from __future__ import annotations

import argparse
import logging
import re
import tempfile
import time
from pathlib import Path

from craneassist.errors import InvalidInput

log = logging.getLogger(__name__)

CHROMIUM = "/usr/bin/chromium"
#: the viewer's top-bar note while data is still arriving
LATENCY = re.compile(r"\d s latency")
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
    """One episode of ``policy`` on evaluation pile ``pile`` recorded to ``path`` (.rrd);
    returns the last info."""
    from craneassist.policies import load
    from craneassist.sim.config import EnvConfig
    from craneassist.sim.env import make_env
    from craneassist.view.recorder import EpisodeRecorder

    pol = load(policy)
    env = make_env(EnvConfig(pile_library="eval", difficulty=difficulty))
    try:
        with EpisodeRecorder(path, zones=zones, recording_name=f"{policy} on pile {pile}") as view:
            obs, info = env.reset(seed=pile, options={"pile": pile, "difficulty": difficulty})
            pol.reset()
            view.log_reset(env, obs, info)
            done = False
            while not done:
                cmd = pol.act(obs, info)
                obs, _, term, trunc, info = env.step(env.action_from_command(cmd))
                view.log_step(env, obs, info, cmd)
                done = term or trunc
    finally:
        env.close()
    return info


def screenshot(
    rrd: Path,
    out: Path,
    wait: float = 45.0,
    max_wait: float = 240.0,
    size: tuple[int, int] = (1600, 900),
    chromium: str = CHROMIUM,
) -> Path:
    """Serve ``rrd`` in the web viewer on loopback, open it in Chromium, wait ``wait`` [s]
    for it to render, then up to ``max_wait`` [s] more while it still loads the recording,
    and write a PNG screenshot to ``out``."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        raise InvalidInput("the screenshot needs Playwright: pip install playwright") from exc
    if not Path(chromium).is_file():
        raise InvalidInput(f"no Chromium at {chromium}: apt-get install chromium")
    from craneassist.view.sink import WebViewer

    out.parent.mkdir(parents=True, exist_ok=True)
    with WebViewer(web_port=0, grpc_port=0, rrd=rrd) as viewer, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": size[0], "height": size[1]})
            page.goto(viewer.url)
            log.info("waiting %.0f s for the viewer at %s to render", wait, viewer.url)
            time.sleep(wait)
            # while the viewer still ingests, its top bar shows "<n> s latency"
            end = time.monotonic() + max_wait
            while time.monotonic() < end and page.get_by_text(LATENCY).count():
                time.sleep(5.0)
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
    parser.add_argument("--pile", type=int, default=0, help="evaluation pile index")
    parser.add_argument("--zones", type=Path, default=None, help="geo-fence zone file to draw")
    parser.add_argument(
        "--wait",
        type=float,
        default=45.0,
        help="seconds to let the viewer render before the screenshot",
    )


def run(args: argparse.Namespace) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        rrd = args.rrd or Path(tmp) / "demo.rrd"
        info = record_demo(rrd, args.policy, args.pile, zones=args.zones)
        print(f"recorded {info['steps']} steps of {args.policy!r} on pile {args.pile} to {rrd}")
        screenshot(rrd, args.out, wait=args.wait)
    print(f"screenshot: {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m craneassist.view.screenshot", description=__doc__.split("\n\n")[0]
    )
    configure(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO)
    raise SystemExit(main())
