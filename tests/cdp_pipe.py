"""Headless Chromium driven over the DevTools protocol through a pipe (--remote-debugging-pipe:
commands on fd 3, answers on fd 4, each JSON message ended by a NUL), so a test can press a
control on a page without selenium or a websocket library. Debian's `chromium` package."""

import fcntl
import json
import os
import shutil
import subprocess
import tempfile
import time

CHROMIUM = next(
    (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)),
    None,
)


class Chromium:
    def __init__(self, url: str, width: int = 1200, height: int = 800):
        to_child_r, self._to_child = os.pipe()
        self._from_child, from_child_w = os.pipe()
        # above the fds the child will use, so the dup2 to 3 and 4 cannot clobber them
        hi_r = fcntl.fcntl(to_child_r, fcntl.F_DUPFD, 10)
        hi_w = fcntl.fcntl(from_child_w, fcntl.F_DUPFD, 10)
        os.close(to_child_r)
        os.close(from_child_w)

        def child_fds():
            os.dup2(hi_r, 3)
            os.dup2(hi_w, 4)

        self._profile = tempfile.mkdtemp(prefix="hexdrake-chromium-")
        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
             "--no-first-run", "--disable-background-networking", "--disable-component-update",
             "--disable-sync", f"--user-data-dir={self._profile}", "--enable-unsafe-swiftshader",
             "--use-angle=swiftshader", "--remote-debugging-pipe",
             f"--window-size={width},{height}", url],
            pass_fds=(3, 4, hi_r, hi_w),
            preexec_fn=child_fds,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )  # fmt: skip
        os.close(hi_r)
        os.close(hi_w)
        self._buf = b""
        self._id = 0
        self.session = None
        deadline = time.monotonic() + 30
        while self.session is None:
            pages = [
                t for t in self.call("Target.getTargets")["targetInfos"] if t["type"] == "page"
            ]
            if pages:
                r = self.call("Target.attachToTarget", targetId=pages[0]["targetId"], flatten=True)
                self.session = r["sessionId"]
            elif time.monotonic() > deadline:
                raise RuntimeError("chromium opened no page")
            else:
                time.sleep(0.2)

    def call(self, method: str, session: str | None = None, **params):
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self._to_child, json.dumps(msg).encode() + b"\0")
        while True:
            while b"\0" not in self._buf:
                chunk = os.read(self._from_child, 1 << 16)
                if not chunk:
                    raise RuntimeError("chromium closed the pipe")
                self._buf += chunk
            raw, self._buf = self._buf.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def evaluate(self, js: str):
        r = self.call("Runtime.evaluate", self.session, expression=js, returnByValue=True)
        return r.get("result", {}).get("value")

    def wait_for(self, js: str, timeout: float = 30.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            v = self.evaluate(js)
            if v:
                return v
            time.sleep(0.25)
        raise AssertionError(f"the page never made {js!r} true")

    def screenshot(self, path) -> None:
        import base64

        r = self.call("Page.captureScreenshot", self.session, format="png")
        with open(path, "wb") as f:
            f.write(base64.b64decode(r["data"]))

    def close(self) -> None:
        try:
            self.call("Browser.close")
        except Exception:
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        os.close(self._to_child)
        os.close(self._from_child)
        shutil.rmtree(self._profile, ignore_errors=True)


def click_control_js(name: str) -> str:
    """JS that clicks the Meshcat control-panel row labelled `name` (dat.GUI); true if found."""
    return (
        "(() => { for (const s of document.querySelectorAll('li.cr .property-name')) {"
        f" if (s.textContent.trim() === {json.dumps(name)}) {{ s.click(); return true; }} }}"
        " return false; })()"
    )


def control_labels_js() -> str:
    return (
        "Array.from(document.querySelectorAll('li.cr .property-name'))"
        ".map(s => s.textContent.trim())"
    )
