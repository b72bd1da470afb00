#!/usr/bin/python3
"""A real RTSP camera for sitecap record's tests and benchmarks: GStreamer's RTSP server.

Serves each MOUNT=FILE.mp4 (H.264) as rtsp://127.0.0.1:PORT/MOUNT in an endless loop, like a
camera that never stops: the file's access units are read once, then each client's stream
sends them again and again at the file's frame rate with timestamps that keep rising,
repacketized as RTP H.264 (rtph264pay config-interval=-1: parameter sets before every IDR).
--mjpeg MOUNT serves a Motion JPEG test pattern (a codec sitecap record refuses).
--user/--password require basic authentication.

Runs on Debian's own /usr/bin/python3 with python3-gi and gir1.2-gst-rtsp-server-1.0
(scripts/setup.sh installs them). Prints "ready PORT" on stdout once it listens; stops on
SIGTERM/SIGINT.
"""

import argparse
import signal
import sys

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402

CAPS = "video/x-h264,stream-format=byte-stream,alignment=au"


def read_units(path):
    """The file's access units (Annex B, parameter sets on keyframes) and its frame rate."""
    pipe = Gst.parse_launch(
        f'filesrc location="{path}" ! qtdemux ! h264parse config-interval=-1 '
        f"! {CAPS} ! appsink name=sink sync=false"
    )
    sink = pipe.get_by_name("sink")
    pipe.set_state(Gst.State.PLAYING)
    units, rate, first = [], (25, 1), None
    while True:
        sample = sink.emit("pull-sample")
        if sample is None:
            break
        s = sample.get_caps().get_structure(0)
        ok, num, den = s.get_fraction("framerate")
        if ok and num > 0:
            rate = (num, den)
        buf = sample.get_buffer()
        key = not buf.has_flags(Gst.BufferFlags.DELTA_UNIT)
        dts = buf.dts if buf.dts != Gst.CLOCK_TIME_NONE else buf.pts
        if first is None:
            first = dts
        # Presentation time relative to the first decode time: B-frames keep their order.
        pts_off = (buf.pts - first) if buf.pts != Gst.CLOCK_TIME_NONE else None
        units.append((buf.extract_dup(0, buf.get_size()), key, pts_off))
    pipe.set_state(Gst.State.NULL)
    if not units:
        sys.exit(f"rtsp-server: {path}: no H.264 access units (give an H.264 MP4)")
    return units, rate


class Looping(GstRtspServer.RTSPMediaFactory):
    """Each client's media pushes the units from an appsrc, paced by a timer."""

    def __init__(self, units, rate):
        super().__init__()
        self.units = units
        self.duration = Gst.util_uint64_scale(Gst.SECOND, rate[1], rate[0])
        self.set_launch(
            f'( appsrc name=src is-live=true format=time caps="{CAPS},framerate={rate[0]}/{rate[1]}" '
            f"! h264parse config-interval=-1 ! rtph264pay name=pay0 pt=96 config-interval=-1 )"
        )
        self.set_shared(False)
        self.connect("media-configure", self.on_configure)

    def on_configure(self, _factory, media):
        src = media.get_element().get_by_name("src")
        state = {"n": 0, "base": None, "done": False}

        def push():
            # Each tick sends every unit due by now: the pace follows the pipeline's clock,
            # never the timer's drift.
            if state["done"]:
                return False
            t = src.get_current_running_time()
            if t == Gst.CLOCK_TIME_NONE:
                return True  # not playing yet (the SDP waits for the first units' caps)
            if state["base"] is None:
                state["base"] = t
            while state["base"] + state["n"] * self.duration <= t + self.duration:
                loop, i = divmod(state["n"], len(self.units))
                data, key, pts_off = self.units[i]
                buf = Gst.Buffer.new_wrapped(data)
                start = state["base"] + loop * len(self.units) * self.duration
                buf.dts = start + i * self.duration
                buf.pts = buf.dts if pts_off is None else start + pts_off
                buf.duration = self.duration
                if not key:
                    buf.set_flags(Gst.BufferFlags.DELTA_UNIT)
                if src.emit("push-buffer", buf) != Gst.FlowReturn.OK:
                    break
                state["n"] += 1
            return True

        def stop(_media):
            state["done"] = True

        media.connect("unprepared", stop)
        GLib.timeout_add(10, push)


def mjpeg_factory():
    f = GstRtspServer.RTSPMediaFactory()
    f.set_launch(
        "( videotestsrc is-live=true ! video/x-raw,format=I420,width=320,height=240,framerate=10/1 "
        "! jpegenc ! rtpjpegpay name=pay0 pt=26 )"
    )
    return f


def pairs(values, flag):
    out = []
    for v in values or []:
        mount, sep, path = v.partition("=")
        if not sep or not mount or not path:
            sys.exit(f"rtsp-server: {flag} {v!r}: write MOUNT=FILE")
        out.append((mount, path))
    return out


def protect(server, factories, user, password):
    """Basic authentication: only USER:PASSWORD may open or play a mount."""
    auth = GstRtspServer.RTSPAuth()
    token = GstRtspServer.RTSPToken()
    token.set_string("media.factory.role", "camera")
    auth.add_basic(GstRtspServer.RTSPAuth.make_basic(user, password or ""), token)
    server.set_auth(auth)
    for f in factories:
        perms = GstRtspServer.RTSPPermissions()
        perms.add_permission_for_role("camera", "media.factory.access", True)
        perms.add_permission_for_role("camera", "media.factory.construct", True)
        f.set_permissions(perms)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--mount", action="append", help="MOUNT=FILE.mp4 (H.264), repeatable")
    ap.add_argument("--mjpeg", action="append", help="MOUNT serving Motion JPEG")
    ap.add_argument("--user")
    ap.add_argument("--password")
    a = ap.parse_args()

    Gst.init(None)
    server = GstRtspServer.RTSPServer()
    server.set_address("127.0.0.1")
    server.set_service(str(a.port))
    mounts = server.get_mount_points()
    factories = []
    for mount, path in pairs(a.mount, "--mount"):
        units, rate = read_units(path)
        factories.append(Looping(units, rate))
        mounts.add_factory("/" + mount, factories[-1])
    for mount in a.mjpeg or []:
        factories.append(mjpeg_factory())
        mounts.add_factory("/" + mount, factories[-1])
    if a.user:
        protect(server, factories, a.user, a.password)
    if server.attach(None) == 0:
        sys.exit(f"rtsp-server: cannot listen on 127.0.0.1:{a.port}")
    loop = GLib.MainLoop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        GLib.unix_signal_add(GLib.PRIORITY_DEFAULT, sig, loop.quit)
    print(f"ready {a.port}", flush=True)
    loop.run()


if __name__ == "__main__":
    main()
