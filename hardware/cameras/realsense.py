"""Intel RealSense colour camera (Camera role) via pyrealsense2, imported only on ``connect()``.

Without the optional package (``pip install 'open-teledex[realsense]'``) ``connect()`` raises
:class:`DeviceUnavailable`; building the device (features, sizes) never needs it.

Time: each frame's device timestamp (ms, the camera's clock or librealsense's global time
domain) is mapped onto ``time.monotonic_ns()`` of this process with an ``OffsetEstimator``
fed with (device stamp, our receive stamp) pairs - the minimum of receive - device over a
window is the offset plus the smallest transport delay, so the mapped stamp is the exposure
time to within the jitter of that delay. Frames the camera dropped show as gaps in the frame
number (``gaps_seen``); frames nobody picked up before the next one are counted ``overwritten``.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from teledex.hardware.cameras.base import CameraBase
from teledex.hardware.errors import DeviceInitError, DeviceUnavailable
from teledex.hardware.roles import Frame
from teledex.sync.clock import OffsetEstimator

__all__ = ["RealSenseCamera"]


class RealSenseCamera(CameraBase):
    """One RealSense colour stream (``width`` x ``height`` rgb8 @ ``fps``), optional aligned depth.

    ``serial`` picks the device (None: the first one). ``timeout_s``: the largest frame age
    ``read_latest`` accepts once frames flowed (then DeviceTimeout).
    """

    def __init__(
        self,
        name: str = "top",
        model: str = "D455",
        serial: str | None = None,
        width: int = 640,
        height: int = 480,
        fps: float = 30.0,
        depth: bool = False,
        timeout_s: float = 1.0,
    ) -> None:
        super().__init__(name, fps, timeout_s)
        self.model = model
        self.serial = serial or ""
        self.width = int(width)
        self.height = int(height)
        self.depth = bool(depth)
        self.frame_id = f"cam_{name}_optical_frame"
        self._rs: Any = None
        self._pipe: Any = None
        self._align: Any = None
        self._intr: dict[str, Any] | None = None
        self._offset = OffsetEstimator(window=512)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _open(self) -> None:
        try:
            import pyrealsense2 as rs  # type: ignore[import-not-found]
        except ImportError as e:
            raise DeviceUnavailable(
                f"camera {self.name}: RealSense {self.model} needs pyrealsense2, which is not installed "
                f"(pip install 'open-teledex[realsense]'): {e}"
            ) from e
        self._rs = rs
        cfg = rs.config()
        if self.serial:
            cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, int(self.fps))
        if self.depth:
            cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, int(self.fps))
        pipe = rs.pipeline()
        try:
            profile = pipe.start(cfg)
        except RuntimeError as e:
            which = f"serial {self.serial}" if self.serial else "any device"
            raise DeviceUnavailable(
                f"camera {self.name}: cannot start RealSense {self.model} ({which}) "
                f"{self.width}x{self.height}@{self.fps:g}: {e}"
            ) from e
        try:
            dev = profile.get_device()
            self.serial = self.serial or str(dev.get_info(rs.camera_info.serial_number))
            vsp = profile.get_stream(rs.stream.color).as_video_stream_profile()
            i = vsp.get_intrinsics()
            self._intr = {
                "fx": float(i.fx),
                "fy": float(i.fy),
                "cx": float(i.ppx),
                "cy": float(i.ppy),
                "D": [float(c) for c in i.coeffs],
                "model": str(i.model),
            }
            self._depth_scale = float(dev.first_depth_sensor().get_depth_scale()) if self.depth else 0.0
            self._align = rs.align(rs.stream.color) if self.depth else None
        except Exception as e:
            pipe.stop()
            raise DeviceInitError(f"camera {self.name}: RealSense {self.model} profile query failed: {e}") from e
        self._pipe = pipe
        self._stop.clear()
        self._thread = threading.Thread(target=self._rx_loop, name=f"{self.name}-realsense", daemon=True)
        self._thread.start()

    def _shutdown(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._pipe is not None:
            try:
                self._pipe.stop()
            except RuntimeError:
                pass
            self._pipe = None

    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            try:
                fs = self._pipe.wait_for_frames(200)
            except RuntimeError:
                self.count("timeout")
                continue
            t_rx = time.monotonic_ns()
            try:
                if self._align is not None:
                    fs = self._align.process(fs)
                color = fs.get_color_frame()
                if not color:
                    self.count("no_color")
                    continue
                number = int(color.get_frame_number())
                dev_ns = int(round(float(color.get_timestamp()) * 1e6))
                self._offset.add(dev_ns, t_rx)
                t_cap = self._offset.to_local(dev_ns)
                rgb = np.asanyarray(color.get_data()).reshape(self.height, self.width, 3).copy()
                depth = None
                if self.depth:
                    d = fs.get_depth_frame()
                    if d:
                        depth = np.asanyarray(d.get_data()).astype(np.float32) * self._depth_scale
            except Exception:  # never let a bad frame end the thread
                self.count("malformed")
                continue
            self._deliver(Frame(rgb=rgb, t_capture_ns=t_cap, seq=number, depth=depth), t_rx)

    # -- Camera API --------------------------------------------------------------------------
    def intrinsics(self) -> dict[str, float]:
        if self._intr is None:
            raise DeviceInitError(f"camera {self.name}: intrinsics are known after connect()")
        return {k: self._intr[k] for k in ("fx", "fy", "cx", "cy")}

    def camera_info(self) -> dict[str, Any]:
        i = self.intrinsics()
        assert self._intr is not None
        model = self._intr["model"].lower()
        return {
            "width": self.width,
            "height": self.height,
            "fps": self.fps,
            "K": [[i["fx"], 0.0, i["cx"]], [0.0, i["fy"], i["cy"]], [0.0, 0.0, 1.0]],
            "D": list(self._intr["D"]),
            "distortion_model": "plumb_bob" if "brown" in model or "none" in model else model,
            "serial": self.serial,
            "frame_id": self.frame_id,
        }

    def _describe(self) -> str:
        return f"RealSense {self.serial or self.model}"

    def latency_ms(self) -> dict[str, float]:
        return {}
