"""A meshcat scene held in this process: the server's own scene tree and static export,
without a server.

    vis = recording_visualizer()
    draw_points(vis, "measured", points_mm, (0.1, 0.65, 0.2))
    write_static_html(vis, "scene.html")     # what a server's static export writes

A static file needs no server: a :class:`MeshcatServer` is a child process (0.3 s to
start), every command a ZMQ round trip, and the whole scene comes back as the page. Here
each command goes straight to the handler of meshcat's ``ZMQWebSocketBridge``
(``handle_zmq``, the server's code), whose replies land in this process instead of on a
socket: the same tree, the same page, byte for byte.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ._common import ViewerError, import_meshcat

if TYPE_CHECKING:
    from meshcat import Visualizer

__all__ = ["SceneRecorder", "recording_visualizer", "send_packed"]


class _Replies:
    """Where the bridge's handler sends its answers (a ZMQ socket's ``send``, in a server)."""

    def __init__(self) -> None:
        self.last = b""

    def send(self, data: bytes) -> None:
        self.last = data


class SceneRecorder:
    """A meshcat window (what ``meshcat.Visualizer`` sends its commands to) that keeps the
    scene here: :meth:`get_scene` is the static page a server would return."""

    def __init__(self) -> None:
        import_meshcat()
        from meshcat.servers.tree import SceneTree
        from meshcat.servers.zmqserver import ZMQWebSocketBridge

        bridge = ZMQWebSocketBridge.__new__(ZMQWebSocketBridge)  # its handler, not its sockets or web server
        self._replies = _Replies()
        bridge.tree, bridge.websocket_pool, bridge.zmq_socket = SceneTree(), set(), self._replies
        self._bridge = bridge
        self.frames: list[tuple[bytes, bytes, bytes]] = []
        """Every command received, as a server receives it: (type, path, msgpack data)."""

    def send(self, command: object) -> None:
        """A meshcat command (``meshcat.commands``), packed as ``ViewerWindow.send`` packs it."""
        import umsgpack

        data = command.lower()  # type: ignore[attr-defined]
        self.send_packed(data["type"], data["path"], umsgpack.packb(data))

    def send_packed(self, kind: str, path: str, data: bytes) -> None:
        """A command already packed (msgpack ``data``), as a server's ZMQ socket receives it."""
        frames = (kind.encode("utf-8"), path.encode("utf-8"), data)
        self._bridge.handle_zmq(list(frames))
        if self._replies.last != b"ok":
            raise ViewerError(f"meshcat's scene refused a {kind!r} command: {self._replies.last!r}")
        self.frames.append(frames)

    def get_scene(self) -> str:
        """The static page of the scene (``Visualizer.static_html()``)."""
        self._bridge.handle_zmq([b"get_scene"])
        return self._replies.last.decode("utf-8")


def recording_visualizer() -> Visualizer:
    """A ``meshcat.Visualizer`` on a new :class:`SceneRecorder`."""
    meshcat = import_meshcat()
    return meshcat.Visualizer(window=SceneRecorder())


def send_packed(vis: Visualizer, kind: str, path: str, data: bytes) -> None:
    """Send a command packed beforehand (msgpack ``data``) to ``vis``'s window: a
    :class:`SceneRecorder`, or a server's (what ``ViewerWindow.send`` does after packing)."""
    window = vis.window
    if isinstance(window, SceneRecorder):
        window.send_packed(kind, path, data)
        return
    window.zmq_socket.send_multipart([kind.encode("utf-8"), path.encode("utf-8"), data])
    window.zmq_socket.recv()
