"""The meshcat server in a child process (127.0.0.1 only), and a scene as static HTML: a
self-contained file, or inline in a notebook."""

from __future__ import annotations

import contextlib
import io
import os
import select
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..files import write_text_atomic
from ._common import ViewerError, import_meshcat

if TYPE_CHECKING:
    from IPython.display import HTML
    from meshcat import Visualizer

__all__ = ["MeshcatServer", "inline_html", "write_static_html"]

_SERVER_CODE = r"""
import os, sys, threading, time
from meshcat.servers import zmqserver

class LocalBridge(zmqserver.ZMQWebSocketBridge):
    # meshcat binds ZMQ to 127.0.0.1 but its web server to every interface: not here.
    def make_app(self):
        app = super().make_app()
        listen = app.listen
        app.listen = lambda port, **kw: listen(port, address="127.0.0.1", **kw)
        return app

def stop_with_parent(parent):
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(0)

threading.Thread(target=stop_with_parent, args=(int(sys.argv[1]),), daemon=True).start()
bridge = LocalBridge(host="127.0.0.1")
print("zmq_url=" + bridge.zmq_url, flush=True)
print("web_url=" + bridge.web_url, flush=True)
os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
bridge.run()
"""


class MeshcatServer:
    """A meshcat server in a child process, on 127.0.0.1 only (web page and ZMQ).

    A context manager: the server stops when the block ends (and, should this process
    die, on its own within a second). ``web_url`` is the page to open in a browser.
    """

    def __init__(self, timeout_s: float = 30.0):
        import_meshcat()
        self._visualizers: list[Any] = []
        self.process = subprocess.Popen(
            [sys.executable, "-u", "-c", _SERVER_CODE, str(os.getpid())],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
            start_new_session=True,  # Ctrl-C goes to this process alone, which then stops the server
        )
        try:
            urls = self._read_urls(timeout_s)
        except BaseException:
            self.close()
            raise
        self.zmq_url, self.web_url = urls["zmq_url"], urls["web_url"]

    def _read_urls(self, timeout_s: float) -> dict[str, str]:
        """The ``zmq_url=`` and ``web_url=`` lines the server prints when it is up."""
        assert self.process.stdout is not None  # noqa: S101 (a pipe, set above)
        fd, text, deadline = self.process.stdout.fileno(), b"", time.monotonic() + timeout_s
        while True:
            urls = dict(line.split("=", 1) for line in text.decode("utf-8", "replace").splitlines()
                        if "=" in line)
            if "zmq_url" in urls and "web_url" in urls:
                return urls
            ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                raise ViewerError(f"the meshcat server did not start within {timeout_s:g} s")
            chunk = os.read(fd, 4096)
            if not chunk:
                self.process.wait()
                raise ViewerError(
                    f"the meshcat server exited with status {self.process.returncode} "
                    f"(run `{sys.executable} -m meshcat.servers.zmqserver` to see why)"
                )
            text += chunk

    def visualizer(self, timeout_s: float = 120.0) -> Visualizer:
        """A new ``meshcat.Visualizer`` connected to this server.

        A request that gets no answer within ``timeout_s`` raises ``zmq.Again``
        instead of blocking for ever.
        """
        import zmq

        meshcat = import_meshcat()
        with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints the URL: we don't
            vis = meshcat.Visualizer(zmq_url=self.zmq_url)
        socket = vis.window.zmq_socket
        socket.setsockopt(zmq.RCVTIMEO, int(timeout_s * 1000))
        socket.setsockopt(zmq.SNDTIMEO, int(timeout_s * 1000))
        socket.setsockopt(zmq.LINGER, 0)
        self._visualizers.append(vis)
        return vis

    @property
    def running(self) -> bool:
        return self.process.poll() is None

    def close(self) -> None:
        """Disconnect the visualizers and stop the server."""
        for vis in self._visualizers:
            vis.window.zmq_socket.close(linger=0)
        self._visualizers.clear()
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self.process.stdout is not None:
            self.process.stdout.close()

    def __enter__(self) -> MeshcatServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_static_html(vis: Visualizer, path: str | Path) -> Path:
    """Write meshcat's static export of the scene (``vis.static_html()``) to ``path``.

    The file is self-contained (viewer code and scene inline) and opens from ``file://``.
    Written to a temporary file beside ``path`` and renamed into place.
    """
    return write_text_atomic(path, vis.static_html())


def inline_html(html: str, height_px: int = 480) -> HTML:
    """A static scene (``vis.static_html()`` or a ``scene.html``'s text) shown inline in a
    notebook: an iframe whose ``srcdoc`` is the page, so nothing is served or fetched."""
    import html as html_lib

    from IPython.display import HTML

    return HTML(
        f'<iframe srcdoc="{html_lib.escape(html, quote=True)}" width="100%" '
        f'height="{int(height_px)}" style="border: 1px solid #ccc"></iframe>'
    )


def chromium() -> str | None:
    """The Chromium executable on PATH (``chromium`` or ``chromium-browser``), or None."""
    import shutil

    return shutil.which("chromium") or shutil.which("chromium-browser")


def snapshot_png(html: str | Path, png: str | Path, size_px: tuple[int, int] = (800, 600),
                 profile: str | Path | None = None, timeout_s: float = 120.0) -> Path | None:
    """A still picture of a static scene page (:func:`write_static_html`): headless
    Chromium's rendering of ``html`` at ``size_px``, WebGL by SwiftShader, written to
    ``png``. For where a page cannot run (a notebook on a code host strips iframes and
    scripts). None when no Chromium is installed; a :class:`ViewerError` when it fails or
    takes over ``timeout_s`` (a scene of many meshes, 18 MB, may never finish in SwiftShader).
    ``profile`` is Chromium's user-data directory (default: a temporary one)."""
    import tempfile

    executable = chromium()
    if executable is None:
        return None
    png = Path(png)
    with tempfile.TemporaryDirectory(prefix="ta40-chromium-") as scratch:
        cmd = [executable, "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
               "--enable-unsafe-swiftshader", "--disable-background-networking",
               "--disable-component-update", "--disable-sync", "--no-first-run",
               f"--user-data-dir={profile or scratch}", f"--screenshot={png.resolve()}",
               f"--window-size={int(size_px[0])},{int(size_px[1])}", "--virtual-time-budget=3000",
               Path(html).resolve().as_uri()]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired as err:
            raise ViewerError(f"chromium did not render {html} within {timeout_s:g} s") from err
    if proc.returncode != 0 or not png.exists():
        raise ViewerError(f"chromium could not render {html}: {proc.stderr[-500:]}")
    return png


def show_scene_file(path: str | Path, height_px: int = 480, timeout_s: float = 90.0) -> None:
    """In a notebook, a scene file (:func:`write_static_html`): a still picture of it, which
    the notebook keeps, so that a code host and a fresh clone show the scene too
    (:func:`snapshot_png`; none without Chromium, or when it fails: said on stderr), and the
    live scene, an iframe on the file, which a running Jupyter displays (a code host strips it)."""
    from IPython.display import Image, display

    path = Path(path)
    try:
        still = snapshot_png(path, path.with_suffix(".png"), (720, 480), timeout_s=timeout_s)
    except ViewerError as err:  # a scene too heavy for a software renderer: no picture
        print(f"no still picture: {err}", file=sys.stderr)
        still = None
    if still is not None:
        display(Image(filename=str(still)))
    display({"text/html": f'<iframe src="{path.as_posix()}" width="100%" height="{int(height_px)}" '
                          'style="border: 1px solid #ccc"></iframe>',
             "text/plain": f"3D scene: {path.as_posix()}"}, raw=True)
