"""Check what a browser sends before viser applies it to a GUI handle.

viser 1.1.1's ``GuiApi._handle_gui_updates`` sets whatever attribute of a handle's state an
update message names, and then broadcasts it: a client that sends
``{"update_cb": []}`` for the "Stop robot" button strips the server's callback from it, and
``{"removed": true}`` hides the handle from every later click. viser's own page only ever
sends ``{"value": ...}``. :func:`guard_gui_updates` puts a check in front of viser's
handler (on the server's GUI and on each client's own GUI): an update is applied only when

- it names exactly the ``value`` of an input that exists;
- the value fits the input (a dropdown's options, a slider's or number's range, finite);
- ``may_change(client_id, handle)`` says that this client may change it (the operator
  page: viewers may not change a shared input).

A refused update is dropped before viser sees it, so no other client hears of it, and
``on_refused`` is told (the page sends the client the value the server holds, so that the
client's own field, which it changed before sending, shows the truth again).

viser also takes a file upload aimed at any input's id (``_handle_file_transfer_start``
checks only that the id exists) and then sets that input's value to the file and runs its
callbacks; uploads are let through only to upload buttons that the client may change.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

from viser import GuiUploadButtonHandle, _messages

log = logging.getLogger(__name__)

MayChange = Callable[[int, Any], bool]  # (client_id, handle) -> may this client change it
OnRefused = Callable[[int, Any, str], None]  # (client_id, handle, why)
OnUnknown = Callable[[int, str], None]  # (client_id, uuid) of an input this GUI does not hold
OnSeen = Callable[[int, str, Any], None]  # (client_id, uuid, handle or None): each, in order
OnApplied = Callable[[int, Any], None]  # (client_id, handle): an update viser has applied
NOT_YOURS = "this client may not change it"  # the refusal when may_change says no


def check_update(handle: Any, updates: Any) -> str | None:
    """Why an update of ``handle`` (a viser input handle) is malformed; None when it is fine."""
    if not isinstance(updates, dict) or set(updates) != {"value"}:
        keys = sorted(updates) if isinstance(updates, dict) else type(updates).__name__
        return f"only an input's value may be set, not {keys}"
    value = updates["value"]
    current = handle._impl.value
    if handle._impl.is_button:
        return None if value is True else f"a button press carries true, not {value!r}"
    if isinstance(current, bool):
        return None if isinstance(value, bool) else f"expected true or false, got {value!r}"
    if isinstance(current, str):
        if not isinstance(value, str):
            return f"expected text, got {type(value).__name__}"
        options = getattr(handle, "options", None)
        if options is not None and value not in options:
            return f"{value!r} is not one of the options"
        return None
    if isinstance(current, (int, float)):
        lo, hi = getattr(handle, "min", None), getattr(handle, "max", None)
        return _number_problem(value, lo, hi)
    if isinstance(current, tuple) and current and all(_is_number(v) for v in current):
        # A vector input (the place point): as many finite numbers, each within its bounds.
        if not isinstance(value, (list, tuple)) or len(value) != len(current):
            return f"expected {len(current)} numbers, got {value!r}"
        n = len(current)
        los = getattr(handle, "min", None) or (None,) * n
        his = getattr(handle, "max", None) or (None,) * n
        for v, lo, hi in zip(value, los, his, strict=False):
            why = _number_problem(v, lo, hi)
            if why:
                return why
        return None
    return f"inputs of type {type(current).__name__} are not accepted from a client"


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _number_problem(value: Any, lo: Any, hi: Any) -> str | None:
    """Why ``value`` is not a finite number in [lo, hi] (None: unbounded there), or None."""
    if not _is_number(value):
        return f"expected a number, got {value!r}"
    if not math.isfinite(value):
        return f"expected a finite number, got {value!r}"
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        return f"{value} is outside [{lo}, {hi}]"
    return None


def guard_gui_updates(
    gui: Any,
    may_change: MayChange,
    on_refused: OnRefused,
    on_unknown: OnUnknown | None = None,
    on_seen: OnSeen | None = None,
    on_applied: OnApplied | None = None,
) -> None:
    """Put the check in front of viser's update handler of ``gui`` (a ``viser.GuiApi``, the
    server's or one client's).

    viser hands every client message to the server's GUI and to the sender's own GUI, so an
    input that one of them does not hold is normal; ``on_unknown`` hears of those (a
    client's GUI: a button removed since the page drew it). ``on_seen`` hears of every
    update message first, on the server's event loop in the order the client sent them,
    before any of it is applied: what it reads of the other inputs is what the earlier
    messages left (a button's own callback runs later, on viser's thread pool, when later
    messages may have changed them). ``on_applied`` hears of each update that viser has
    applied, on the event loop too, right after it."""
    original = gui._handle_gui_updates
    interface = gui._websock_interface
    interface.unregister_handler(_messages.GuiUpdateMessage, original)

    async def guarded(client_id: int, message: _messages.GuiUpdateMessage) -> None:
        handle = gui._gui_input_handle_from_uuid.get(message.uuid)
        if on_seen is not None:
            on_seen(client_id, message.uuid, handle)
        if handle is None:
            if on_unknown is not None:
                on_unknown(client_id, message.uuid)
            return
        why = check_update(handle, message.updates)
        if why is None and not may_change(client_id, handle):
            why = NOT_YOURS
        if why is not None:
            label = getattr(handle, "label", message.uuid)
            log.warning("client %s: refused an update of %r: %s", client_id, label, why)
            on_refused(client_id, handle, why)
            return
        await original(client_id, message)
        if on_applied is not None:
            on_applied(client_id, handle)

    interface.register_handler(_messages.GuiUpdateMessage, guarded)

    upload = gui._handle_file_transfer_start
    interface.unregister_handler(_messages.FileTransferStartUpload, upload)

    def guarded_upload(client_id: int, message: _messages.FileTransferStartUpload) -> None:
        handle = gui._gui_input_handle_from_uuid.get(message.source_component_uuid)
        if handle is None:
            return
        if not isinstance(handle, GuiUploadButtonHandle) or not may_change(client_id, handle):
            label = getattr(handle, "label", message.source_component_uuid)
            log.warning("client %s: refused an upload into %r", client_id, label)
            on_refused(client_id, handle, "this input takes no file")
            return
        upload(client_id, message)

    interface.register_handler(_messages.FileTransferStartUpload, guarded_upload)


_HELD = object()  # send_value's default: the value the server holds now


def send_value(client: Any, handle: Any, value: Any = _HELD) -> None:
    """Send one client the value the server holds for ``handle`` (its field shows the truth),
    or ``value``: the one a verb read from it."""
    if handle is None or handle._impl.is_button:
        return
    value = handle._impl.value if value is _HELD else value
    client._websock_connection.queue_message(
        _messages.GuiUpdateMessage(handle._impl.uuid, {"value": value})
    )
