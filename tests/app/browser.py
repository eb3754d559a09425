"""Drive the viser page in headless Chromium (Debian's ``chromium``, no browser download).

viser's labels are not tied to their inputs, so fields are found by their visible label:
the nearest ancestor of the label's text that also holds an input. Each action is one
page script (React may replace a DOM node between two calls), and events are dispatched
from it rather than through Playwright's pointer actions: those wait for stable animation
frames, and software WebGL on a loaded 2-core machine can take seconds per frame. React's
handlers see the same input and click events either way.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

# The screenshot script's launch flags and browser lookup (software WebGL, no sandbox).
from scripts.screenshot import CHROMIUM_ARGS
from scripts.screenshot import find_chromium as chromium_path

__all__ = [
    "CHROMIUM_ARGS",
    "canvas_box",
    "choose",
    "chromium_path",
    "click",
    "fill",
    "open_page",
    "page_text",
    "press_until",
    "read",
    "screenshot",
    "shift_click",
    "type_and_press",
    "view_pixel",
    "wait_text",
]

_FIND_INPUT = """(label) => {
  const leaves = [...document.querySelectorAll('label, div, span, p')].filter(
    e => e.children.length === 0 && e.textContent.trim() === label && e.offsetParent !== null);
  for (const leaf of leaves) {
    let p = leaf.parentElement;
    for (let k = 0; k < 5 && p; k++, p = p.parentElement) {
      const inp = [...p.querySelectorAll('input')].find(
        i => i.type !== 'hidden' && i.offsetParent !== null);
      if (inp) return inp;
    }
  }
  return null;
}"""

_SET_VALUE = """([label, value]) => {
  const el = (FIND)(label);
  if (!el) return false;
  const setter = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, 'value').set;
  el.focus();
  if (el.value === value) {  // React sends nothing for an unchanged value: change it first
    setter.call(el, '');
    el.dispatchEvent(new Event('input', {bubbles: true}));
  }
  setter.call(el, value);
  el.dispatchEvent(new Event('input', {bubbles: true}));
  el.dispatchEvent(new Event('change', {bubbles: true}));
  el.blur();
  return true;
}""".replace("FIND", _FIND_INPUT)

_GET_VALUE = """(label) => {
  const el = (FIND)(label);
  return el ? el.value : null;
}""".replace("FIND", _FIND_INPUT)

_OPEN_DROPDOWN = """(label) => {
  const el = (FIND)(label);
  if (!el) return false;
  el.focus();
  el.click();
  return true;
}""".replace("FIND", _FIND_INPUT)

_CLICK_BUTTON = """(name) => {
  const b = [...document.querySelectorAll('button')].find(
    b => b.innerText.trim() === name && b.offsetParent !== null);
  if (!b || b.disabled) return false;
  b.click();
  return true;
}"""

_TYPE_AND_PRESS = """([fields, prefix]) => {
  const set = (SET);
  const b = [...document.querySelectorAll('button')].find(
    b => b.innerText.trim().startsWith(prefix) && b.offsetParent !== null && !b.disabled);
  if (!b) return false;
  for (const [label, value] of fields) if (!set([label, value])) return false;
  b.click();
  return true;
}""".replace("SET", _SET_VALUE)

_CLICK_OPTION = """(prefix) => {
  const o = [...document.querySelectorAll('[role=option]')].find(
    o => o.innerText.trim().startsWith(prefix));
  if (!o) return false;
  o.dispatchEvent(new MouseEvent('mousedown', {bubbles: true}));
  o.click();
  return true;
}"""


# Software WebGL redraws the scene every animation frame, and Chromium's GPU process drew
# the two pages of the ~18k-Gaussian tabletop at 4 frames per second with ~120 % CPU of the
# 2 cores: the browser test took 362 s. At 1 frame per second it took 170 s (both figures
# with the tabletop's build). Each frame of that tabletop costs the GPU process 1.1-1.5 CPU
# seconds (SwiftShader; 1.1 s at 240x280 px, 1.5 s at 800x640: mostly not the pixels), and a
# page that draws none costs ~0: at 1 frame/s two pages want more than the 2 cores, and a
# page script (one page, 480x560, a busy machine) waited a median 3.5 s for the page's main
# thread; at a frame every 4 s, 4 ms. viser applies a batch of GUI-only messages at once
# when nothing is queued before it, and the others with the next frame, so this delays a
# scene update by at most 4 s; the page still draws everything (see the screenshots).
_SLOW_FRAMES = """(() => {
  const fps = FPS;
  window.requestAnimationFrame = cb => setTimeout(() => cb(performance.now()), 1000 / fps);
})();"""


# A page that needs only the panel (a viewer refused at each step) need not draw: viser draws
# no 3-D frame while its canvas is out of view (react-intersection-observer's inView starts
# false, and this observer never reports). The page keeps its websocket, its panel, its
# camera and its canvas's pointer handlers, and costs the GPU process no frames.
_NO_DRAWING = """(() => {
  window.IntersectionObserver = class {
    observe() {} unobserve() {} disconnect() {} takeRecords() { return []; }
  };
})();"""


def open_page(
    browser,
    url: str,
    *,
    width: int = 900,
    height: int = 800,
    fps: float = 0.25,
    draws: bool = True,
    timeout_s: float = 60,
):
    """A new page on ``url`` with animation frames throttled to ``fps`` (``draws=False``: one
    that never draws the 3-D view, :data:`_NO_DRAWING`); ``page.errors`` collects the page's
    script errors and console errors (for failure messages)."""
    page = browser.new_page(viewport={"width": width, "height": height})
    page.errors = []
    page.on("pageerror", lambda e: page.errors.append(f"pageerror: {e}"))
    page.on(
        "console",
        lambda m: (
            page.errors.append(f"console {m.type}: {m.text}")
            if m.type in ("error", "warning")
            else None
        ),
    )
    page.add_init_script(_SLOW_FRAMES.replace("FPS", repr(float(fps))))
    if not draws:
        page.add_init_script(_NO_DRAWING)
    page.goto(url, timeout=timeout_s * 1000, wait_until="commit")
    return page


def _retry(page, script: str, arg, what: str, timeout_s: float) -> None:
    t_end = time.monotonic() + timeout_s
    while True:
        try:
            if page.evaluate(script, arg):
                return
        except Exception:  # the page was busy re-rendering; try again
            pass
        if time.monotonic() > t_end:
            raise TimeoutError(f"{what} within {timeout_s:.0f} s")
        time.sleep(0.25)


def fill(page, label: str, value: str, timeout_s: float = 30.0) -> None:
    """Type ``value`` into the input labelled ``label`` and give the page time to send it.

    viser's page sends every GUI update through one sender throttled to 50 ms that keeps
    only the latest pending message: a button clicked within 50 ms of typing replaced the
    typed value's update, and the server never had it (on two clean-clone CI runs a Query
    ran with no part). So this waits 0.5 s, then reads the value back (typing it again if
    a re-render replaced the input)."""
    t_end = time.monotonic() + timeout_s
    while True:
        _retry(page, _SET_VALUE, [label, value], f"no visible input labelled {label!r}", timeout_s)
        time.sleep(0.5)
        try:
            if page.evaluate(_GET_VALUE, label) == value:
                return
        except Exception:  # the page was busy re-rendering; type again
            pass
        if time.monotonic() > t_end:
            raise TimeoutError(f"the input labelled {label!r} did not keep {value!r}")


def click(page, name: str, timeout_s: float = 30.0) -> None:
    """Click the visible, enabled button whose text is ``name``."""
    _retry(page, _CLICK_BUTTON, name, f"no enabled button {name!r}", timeout_s)


def type_and_press(page, fields: dict[str, str], prefix: str, timeout_s: float = 30.0) -> None:
    """Type ``fields`` (label -> value) and click the button whose text starts with
    ``prefix`` (as it was before the typing) in one go, as fast as a script can: within
    viser's 50 ms, so the page's last typed change and the press race (see :func:`fill`)."""
    _retry(
        page,
        _TYPE_AND_PRESS,
        [list(fields.items()), prefix],
        f"no inputs {list(fields)} and button {prefix!r}…",
        timeout_s,
    )


def choose(page, label: str, option_prefix: str, timeout_s: float = 30.0) -> None:
    """Pick the first option starting with ``option_prefix`` of a viser (Mantine) dropdown."""
    _retry(page, _OPEN_DROPDOWN, label, f"no visible dropdown labelled {label!r}", timeout_s)
    _retry(page, _CLICK_OPTION, option_prefix, f"no option {option_prefix!r}", timeout_s)


def read(page, label: str) -> str | None:
    """The value that the page's input labelled ``label`` shows (None: not found now)."""
    try:
        return page.evaluate(_GET_VALUE, label)
    except Exception:  # the page was busy re-rendering
        return None


def page_text(page) -> str:
    try:
        return page.evaluate("document.body.innerText")
    except Exception:  # a busy page may miss one poll
        return ""


def wait_text(page, predicate: Callable[[str], bool], timeout_s: float, what: str) -> str:
    """Wait until the page's text satisfies ``predicate``; returns that text."""
    t_end = time.monotonic() + timeout_s
    text = ""
    while time.monotonic() < t_end:
        text = page_text(page) or text
        if predicate(text):
            return text
        time.sleep(0.25)
    errors = "\n".join(getattr(page, "errors", [])[-20:]) or "(none)"
    raise TimeoutError(
        f"waited {timeout_s:.0f} s for {what}; the page says:\n{text[-3000:]}\n"
        f"its last script and console errors:\n{errors}"
    )


def screenshot(page, path, timeout_s: float = 60.0) -> bool:
    """Save a screenshot artefact; False (no failure) when a starved renderer cannot draw one
    in time: pictures are artefacts, not assertions."""
    try:
        page.screenshot(path=str(path), timeout=timeout_s * 1000)
        return True
    except Exception:
        return False


def press_until(
    page,
    name: str,
    predicate: Callable[[str], bool],
    what: str,
    *,
    fields: dict[str, str] | None = None,
    timeout_s: float = 30.0,
    tries: int = 3,
) -> str:
    """Fill ``fields`` (label -> value) and click button ``name``, until the page's text
    satisfies ``predicate`` (each try waits ``timeout_s``); returns that text.

    Each try types the fields again first (see :func:`fill`: a typed value can be lost
    on its way to the server, and pressing again alone does not re-send it)."""
    for attempt in range(tries):
        for label, value in (fields or {}).items():
            fill(page, label, value)
        click(page, name)
        try:
            return wait_text(page, predicate, timeout_s, what)
        except TimeoutError:
            if attempt == tries - 1:
                raise
    raise ValueError(f"press_until: tries must be >= 1, got {tries}")


def canvas_box(page, timeout_s: float = 30.0) -> dict[str, float]:
    """The 3-D view's canvas on the page: x, y, width, height [CSS px]."""
    t_end = time.monotonic() + timeout_s
    while True:
        try:
            box = page.evaluate(
                """() => { const c = document.querySelector('canvas');
                  if (!c) return null; const r = c.getBoundingClientRect();
                  return {x: r.x, y: r.y, width: r.width, height: r.height}; }"""
            )
            if box and box["width"] > 0 and box["height"] > 0:
                return box
        except Exception:  # the page was busy re-rendering
            pass
        if time.monotonic() > t_end:
            raise TimeoutError(f"no 3-D view canvas on the page within {timeout_s:.0f} s")
        time.sleep(0.25)


def view_pixel(
    p_world: Sequence[float],  # [3] a point [m]
    box: dict[str, float],  # the canvas (canvas_box)
    position: Sequence[float],  # [3] the page's camera [m]
    look_at: Sequence[float],  # [3]
    fov_deg: float,  # vertical field of view
) -> tuple[float, float]:  # (x, y) CSS px on the page
    """Where a world point appears in the page's 3-D view (+z up, three.js' perspective
    camera looking from ``position`` at ``look_at``; viser puts pixel k's centre at k + 0.5)."""
    pos, at, p = (tuple(float(v) for v in a) for a in (position, look_at, p_world))
    f = _unit(tuple(a - b for a, b in zip(at, pos)))
    r = _unit((f[1], -f[0], 0.0))  # f x up, up = +z
    u = (r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2], r[0] * f[1] - r[1] * f[0])
    d = tuple(a - b for a, b in zip(p, pos))
    x, y, z = (sum(a * b for a, b in zip(d, e)) for e in (r, u, f))
    if z <= 0:
        raise ValueError(f"view_pixel: {p_world} is behind the camera at {position}")
    t = math.tan(math.radians(fov_deg) / 2)
    ndc_x = x / (z * t * box["width"] / box["height"])
    ndc_y = y / (z * t)
    return (
        box["x"] + (ndc_x + 1) / 2 * box["width"] - 0.5,
        box["y"] + (1 - ndc_y) / 2 * box["height"] - 0.5,
    )


def _unit(v: tuple[float, ...]) -> tuple[float, ...]:
    n = math.sqrt(sum(a * a for a in v))
    return tuple(a / n for a in v)


def shift_click(page, x: float, y: float) -> None:
    """A real Shift+click at page point (x, y) [CSS px]: Playwright's keyboard and mouse go
    through the browser's own input path (hit-testing, pointer events, modifiers); the
    element there must be the 3-D view's canvas, not the panel over it."""
    hit = page.evaluate(
        "([x, y]) => { const e = document.elementFromPoint(x, y); return e ? e.tagName : null; }",
        [x, y],
    )
    if hit != "CANVAS":
        raise ValueError(f"shift_click: ({x:.0f}, {y:.0f}) px is on a {hit}, not the 3-D view")
    page.keyboard.down("Shift")
    try:
        page.mouse.click(x, y)
    finally:
        page.keyboard.up("Shift")
