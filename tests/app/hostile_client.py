"""A viser client that sends what it likes: viser's own wire messages (msgpack over the
websocket, the page's protocol version), written by hand as someone on the network would.

It becomes a connected client the way the page does, with its first camera message. It
never reads what the server sends; the server's state is read in the test instead.
"""

from __future__ import annotations

import time
from typing import Any

import msgspec
import viser
from websockets.sync.client import connect

from app.viewer import camera_message


class HostileClient:
    def __init__(self, server: viser.ViserServer, timeout_s: float = 10.0):
        before = set(server.get_clients())
        self.ws = connect(
            f"ws://127.0.0.1:{server.get_port()}",
            subprotocols=[f"viser-v{viser.__version__}"],
            max_size=None,
            # It never reads: unbounded, what the server sends never backs up into a close
            # that waits out its timeout (a busy page sends many updates).
            max_queue=None,
        )
        self.send(camera_message((1.0, 1.0, 1.0), (0.0, 0.0, 0.0)))
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            new = set(server.get_clients()) - before
            if new:
                self.client_id = new.pop()
                self.handle = server.get_clients()[self.client_id]
                return
            time.sleep(0.02)
        raise TimeoutError("the server never registered the hostile client")

    def send(self, message: dict[str, Any]) -> None:
        self.ws.send(msgspec.msgpack.encode(message))

    def update(self, handle: Any, updates: dict[str, Any]) -> None:
        """A GuiUpdateMessage for ``handle`` (a viser GUI handle), any keys."""
        self.send({"type": "GuiUpdateMessage", "uuid": handle._impl.uuid, "updates": updates})

    def press(self, handle: Any) -> None:
        self.update(handle, {"value": True})

    def upload_empty(self, handle: Any) -> None:
        """A zero-byte file upload aimed at ``handle`` (completes without any part)."""
        self.send(
            {
                "type": "FileTransferStartUpload",
                "source_component_uuid": handle._impl.uuid,
                "transfer_uuid": f"t-{time.monotonic_ns()}",
                "filename": "x.txt",
                "mime_type": "text/plain",
                "part_count": 0,
                "size_bytes": 0,
            }
        )

    def own_input(self, label: str) -> Any:
        """One of this client's own GUI inputs (the passcode field, its Approve button)."""
        hits = [
            h
            for h in self.handle.gui._gui_input_handle_from_uuid.values()
            if getattr(h, "label", "").startswith(label)
        ]
        assert len(hits) == 1, [getattr(h, "label", "?") for h in hits]
        return hits[0]

    def close(self) -> None:
        self.ws.close()


def settle(condition, timeout_s: float = 30.0, what: str = "the server") -> None:
    """Wait until ``condition()`` holds (the server handles messages on its own loop); the
    timeout guards a hang, and a loaded machine may take seconds."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if condition():
            return
        time.sleep(0.02)
    raise AssertionError(f"{what}: condition not met in {timeout_s} s")


def drain(server: viser.ViserServer, client: HostileClient) -> None:
    """Wait until the server has handled what the client sent so far: viser handles one
    client's messages in order, so once an update of a marker input of the client's own
    has landed, every message before it has been handled too."""
    marker = client.handle.gui.add_text(f"marker-{time.monotonic_ns()}", "")
    client.update(marker, {"value": "done"})
    settle(lambda: marker.value == "done", what="the marker update")
    marker.remove()


def shift_click(client: HostileClient, origin, direction) -> None:
    """A shift+click in the 3-D view along the ray ``origin`` + t ``direction`` (world)."""
    client.send(
        {
            "type": "ScenePointerMessage",
            "event_type": "click",
            "ray_origin": list(map(float, origin)),
            "ray_direction": list(map(float, direction)),
            "screen_pos": [[0.5, 0.5]],
            "modifier": "shift",
        }
    )
