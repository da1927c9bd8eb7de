"""A past trial seen again: its recording's ``/debride/view`` channel (and camera images) read
once, then the trial at any trial time: for the page, in the shape of the live view (``GET
/api/trials/{id}/live``); for the 3D scene, as the live feed's own snapshot."""

from __future__ import annotations

import bisect
import json
import threading
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from autonomy.harness.snapshots import (
    ArmSnapshot,
    CameraImages,
    DetectionSnapshot,
    FragmentSnapshot,
    Snapshot,
    StaticScene,
)
from autonomy.scene import Receptacle
from server.live_view import relief_from

CACHED = 4  # recordings kept read, newest first
CAMERAS = {"/camera/left": 0, "/camera/right": 1}
WALL_HEIGHT_M = 0.012  # a recording made before the static view named its receptacle's wall height


class Recording:
    """One recording's views, in time order, its static scene and its camera images."""

    def __init__(self, path: Path | str) -> None:
        self.static: dict[str, Any] = {}
        self.times: list[float] = []
        self.views: list[dict[str, Any]] = []
        self.image_times: list[float] = []
        self.images: list[list[bytes]] = []  # [left, right] JPEGs, by image time
        self._read(Path(path))

    def _read(self, path: Path) -> None:
        # Read as a stream, record by record: a recording still being written (or cut short by
        # a crash) has no summary yet, and ends mid-record; what came before it is kept.
        schemas: dict[int, Schema] = {}
        topics: dict[int, Channel] = {}
        decode: dict[int, Any] = {}
        carried: dict[str, Any] = {"detections": [], "fragments": [], "cloud": None, "paths": {}}
        with open(path, "rb") as f:
            try:
                for record in StreamReader(f, skip_magic=False).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        topics[record.id] = record
                        if record.topic in CAMERAS and record.schema_id in schemas:
                            decode[record.id] = DecoderFactory().decoder_for(
                                record.message_encoding, schemas[record.schema_id]
                            )
                    elif isinstance(record, Message) and record.channel_id in topics:
                        self._message(topics[record.channel_id].topic, record, decode.get(record.channel_id), carried)
            except Exception:  # noqa: BLE001 - the end of what was written (a partial record)
                pass

    def _message(self, topic: str, record: Message, decoder: Any, carried: dict[str, Any]) -> None:
        t = record.log_time / 1e9
        if topic == "/debride/view":
            view = json.loads(record.data)
            if "static" in view:
                self.static = view["static"]
                return
            # A view names the detections, the true fragments and the points only at a new look:
            # the last ones hold until then.
            view.setdefault("detections", carried["detections"])
            carried["detections"] = view["detections"]
            truth = view.setdefault("truth", {})
            for key in ("fragments", "cloud"):
                truth.setdefault(key, carried[key])
                carried[key] = truth[key]
            # and an arm's plan and step only when they changed
            paths = carried["paths"]
            for arm, now in view.get("arms_now", {}).items():
                if "plan" in now:
                    paths[arm] = (now["plan"], now.get("step"))
                now["plan"], now["step"] = paths.get(arm, (None, None))
            self.times.append(float(view["t"]) if view.get("t") is not None else t)  # exact, not the log's ns
            self.views.append(view)
        elif topic in CAMERAS and decoder is not None:
            side = CAMERAS[topic]
            if not self.image_times or self.image_times[-1] != t:
                self.image_times.append(t)
                self.images.append([b"", b""])
            self.images[-1][side] = bytes(decoder(record.data).data)

    @property
    def duration_s(self) -> float:
        """The last snapshot's trial time [s] (0 for an empty recording)."""
        return self.times[-1] if self.times else 0.0

    def _index(self, t: float) -> int:
        return max(bisect.bisect_right(self.times, t) - 1, 0)

    def at(self, t: float) -> dict[str, Any]:
        """The page's view at trial time ``t`` [s]: the last snapshot at or before it (the first
        one before any), belief only, as the page shows it live."""
        view = self.views[self._index(t)] if self.views else {"t": None, "arms_now": {}, "detections": []}
        return {**self.static, **{k: v for k, v in view.items() if k != "truth"}, "duration_s": self.duration_s}

    def static_scene(self) -> StaticScene | None:
        """The static scene as the live feed sent it (None: the recording has none)."""
        if not self.static:
            return None
        r = self.static["receptacle"]
        receptacle = Receptacle(
            tuple(r["centre"]), tuple(r["size"]), float(r.get("wall_height_m", WALL_HEIGHT_M)), float(r["wall_m"])
        )
        relief = relief_from(self.static.get("relief"))
        return StaticScene(tuple(self.static["worksurface"]), receptacle, tuple(self.static["arms"]), relief)  # type: ignore[arg-type]

    def snapshot_at(self, t: float) -> Snapshot | None:
        """The trial at trial time ``t`` [s] as the live feed's snapshot (belief and truth, the
        last look's images), for the 3D scene; None for a recording without views."""
        if not self.views:
            return None
        view = self.views[self._index(t)]
        truth = view.get("truth", {})
        arms: dict[str, ArmSnapshot] = {}
        for arm, true in truth.get("arms", {}).items():
            now = view["arms_now"].get(arm)
            if now is None:
                arms[arm] = ArmSnapshot(np.asarray(true))
                continue
            arms[arm] = ArmSnapshot(
                np.asarray(true),
                np.asarray(now["segments"]),
                now["mode"],
                None if now["tip"] is None else tuple(now["tip"]),  # type: ignore[arg-type]
                None if now["plan"] is None else np.asarray(now["plan"]),
                None if now["step"] is None else np.asarray(now["step"]),
            )
        fragments = tuple(
            FragmentSnapshot(
                k, (0.0, 0.0, float(f["z"])), "surface", np.asarray(f["outline"]), f.get("tissue", "diseased")
            )
            for k, f in enumerate(truth.get("fragments") or ())
        )
        detections = tuple(
            DetectionSnapshot(tuple(d["centroid"]), np.asarray(d["outline"]))  # type: ignore[arg-type]
            for d in view.get("detections") or ()
        )
        cloud = truth.get("cloud")
        k = bisect.bisect_right(self.image_times, float(view["t"])) - 1
        images = CameraImages(self.images[k][0], self.images[k][1], self.image_times[k]) if k >= 0 else None
        return Snapshot(
            float(view["t"]),
            arms,  # type: ignore[arg-type]
            fragments,
            detections,
            None if cloud is None else np.asarray(cloud, dtype=float),
            images,
        )


class Recordings:
    """The recordings read so far (a few, newest first), by path; safe across request threads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._kept: dict[tuple[str, float], Recording] = {}

    def get(self, path: Path) -> Recording:
        """The recording at ``path``, read once (again when it has grown since)."""
        key = (str(path), path.stat().st_mtime)  # a recording still being written is read again
        with self._lock:
            found = self._kept.get(key)
        if found is None:
            found = Recording(path)
            with self._lock:
                self._kept[key] = found
                while len(self._kept) > CACHED:
                    self._kept.pop(next(iter(self._kept)))
        return found
