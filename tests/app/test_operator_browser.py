"""The operator's flow in a real browser (headless Chromium + Playwright, the system browser).

``graspsplats serve`` runs the simulated FR3 in its own process (as an operator would start
it) on a tabletop built from a wrist scan (the session's ``built_tabletop``). One browser
unlocks operator controls, types "mug" / "handle", queries, proposes grasps and picks the
top one; a second browser without the passcode is refused the approval and the grasp
choice, and changes the choice again between the operator's look and press; the first
approves twice: exactly one motion runs, the plan the operator saw, and the simulated lift
succeeds (the mug rises >= 5 cm and is held 3 s), which the page shows. Screenshots go to
tests/artifacts/.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.app.browser import (
    CHROMIUM_ARGS,
    choose,
    chromium_path,
    click,
    open_page,
    press_until,
    read,
    screenshot,
    wait_text,
)

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "tests" / "artifacts"
PASSCODE = "4711"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Server:
    """``graspsplats serve`` in a subprocess; its stdout lines are collected."""

    def __init__(self, args: list[str]):
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
            cwd=ROOT,
        )
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_line(self, prefix: str, timeout_s: float) -> str:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            hits = [ln for ln in self.lines if ln.startswith(prefix)]
            if hits:
                return hits[0]
            if self.proc.poll() is not None:
                break
            time.sleep(0.2)
        raise TimeoutError(
            f"no line {prefix!r} from serve; it said:\n" + "\n".join(self.lines[-40:])
        )

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def _refusals(server: _Server) -> list[str]:
    """The server's log lines of refused changes to the Grasp choice (app.gui_guard)."""
    return [ln for ln in server.lines if "refused an update of 'Grasp'" in ln]


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.e2e
def test_operator_flow_in_two_browsers(built_tabletop) -> None:
    if chromium_path() is None:
        pytest.skip("no chromium on PATH (make test installs Debian's chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    port = _free_port()
    server = _Server(
        [
            f"--source=sim:{built_tabletop.spec}",
            *("--robot", "sim", "--load", str(built_tabletop.scene)),
            *("--port", str(port), "--passcode", PASSCODE, "--no-browser-hint"),
        ]
    )
    try:
        with sync_api.sync_playwright() as pw:
            # Chromium starts while the server imports and loads the scene.
            browser = pw.chromium.launch(executable_path=chromium_path(), args=list(CHROMIUM_ARGS))
            try:
                url = server.wait_line("serving ", 120).split()[-1]
                assert url == f"http://127.0.0.1:{port}"
                server.wait_line("ready: ", 600)
                op = open_page(browser, url, width=800, height=640)
                viewer = open_page(browser, url, width=480, height=560)  # a second client
                # The first sync sends every Gaussian and mesh; software WebGL is slow to take it.
                for page in (op, viewer):
                    wait_text(page, lambda t: "Operator passcode" in t, 240, "the panel")
                press_until(
                    op,
                    "Unlock operator controls",
                    lambda t: "role: operator" in t,
                    "the operator role",
                    fields={"Operator passcode": PASSCODE},
                )
                text = press_until(
                    op,
                    "Query",
                    lambda t: "of part 'handle'" in t,
                    "a selection",
                    fields={"Object": "mug", "Part": "handle"},
                )
                m = re.search(r"selection: (\d+) Gaussians of 'mug', (\d+) of part", text)
                assert m and int(m.group(1)) > int(m.group(2)) > 0, text[-800:]

                click(op, "Propose grasps")
                wait_text(op, lambda t: "grasps: pick one" in t, 60, "grasp proposals")
                choose(op, "Grasp", "#0 ")
                text = wait_text(op, lambda t: "approve to execute" in t, 60, "the plan")
                plan = re.search(r"plan (\w{12}) \(grasp #0\)", text)
                assert plan, text[-800:]
                approve = f"Approve & execute plan {plan.group(1)}"  # the button names the plan
                assert approve in wait_text(op, lambda t: approve in t, 30, "the approve button")
                screenshot(op, ARTIFACTS / "operator_plan.png")

                # The second client, without the passcode, sees the same plan but can neither
                # run it nor change the choice it was made from.
                wait_text(viewer, lambda t: approve in t, 60, "the plan (viewer)")
                click(viewer, approve)
                wait_text(viewer, lambda t: "only the operator may do this" in t, 30, "refusal")
                choose(viewer, "Grasp", "#1 ")
                wait_text(viewer, lambda t: "only the operator may change" in t, 30, "refusal")
                t_end = time.monotonic() + 30
                while not (read(viewer, "Grasp") or "").startswith("#0 "):
                    assert time.monotonic() < t_end, "the viewer's Grasp field kept its change"
                    time.sleep(0.25)

                # Between the operator's look and press, the viewer changes the grasp choice
                # again: what runs is the plan the operator saw. The viewer is closed before
                # the arm moves: with a second page open, or closed, while it moved, the
                # operator's page stopped taking updates in 4 of 5 runs here (two software
                # WebGL pages on 2 cores), though the server had sent them.
                refusals = len(_refusals(server))
                choose(viewer, "Grasp", "#1 ")
                t_end = time.monotonic() + 30
                while len(_refusals(server)) <= refusals:
                    assert time.monotonic() < t_end, "the server never heard the viewer's change"
                    time.sleep(0.1)
                viewer.close()
                click(op, approve)
                click(op, approve)  # a double press runs one motion
                done = server.wait_line("executed ", 180)
                t_done = time.monotonic()
                try:
                    text = wait_text(
                        op,
                        lambda t: "execution: success" in t or "execution: failed" in t,
                        60,
                        "the execution",
                    )
                except TimeoutError as e:
                    said = "\n".join(server.lines[-40:])
                    raise TimeoutError(f"{e}\nthe server said:\n{said}") from None
                screenshot(op, ARTIFACTS / "operator_executed.png")
            finally:
                browser.close()
        # A second motion, had one been queued, would have reported by 2 s after the first (the
        # page's answer and the screenshot took part of those 2 s already).
        time.sleep(max(0.0, t_done + 2.0 - time.monotonic()))
        executed = [ln for ln in server.lines if ln.startswith("executed ")]
        assert len(executed) == 1, executed
        result = json.loads(done[len("executed ") :])
        assert result["kind"] == "grasp" and result["target"] == "mug"
        assert result["plan_hash"].startswith(plan.group(1)), (result, plan.group(1))
        # The top grasp held the mug, and the page reports what the engine measured.
        assert result["ok"], result
        assert result["lift_m"] >= 0.05 and result["held_s"] >= 3.0
        assert "execution: success" in text, text[-600:]
    finally:
        server.stop()
