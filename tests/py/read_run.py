"""Independent read-back of a sitecap run file with the PyPI `mcap` reader and
`mcap-protobuf-support` (no sitecap code): decodes every message from the schema stored in
the file, checks every per-frame record names its frame, and summarises the overlays, the
rectification statuses, the failures and the provenance as one JSON object on stdout."""
import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(path):
    counts, schemas, statuses, failures, trajectories = {}, {}, {}, [], {}
    regions, poses = {}, 0
    overlay = {"boxes_and_zones": 0, "texts": 0}
    scene = {"cylinders": 0, "zone_rings": 0}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schemas[channel.topic] = schema.name
            if schema.name.startswith("sitecap.Frame") or schema.name == "sitecap.Rectification":
                assert decoded.frame.timestamp_ns == message.log_time, channel.topic
            if schema.name == "sitecap.Rectification":
                name = type(decoded).Status.Name(decoded.status)
                statuses[name] = statuses.get(name, 0) + 1
            if schema.name == "sitecap.FrameFailure":
                failures.append({"frame": decoded.frame.frame_index, "stage": decoded.stage,
                                 "reason": decoded.reason})
            if schema.name == "sitecap.FrameTrajectories":
                for a in decoded.agents:
                    trajectories[a.status] = trajectories.get(a.status, 0) + 1
                    if a.status == "ok":
                        assert len(a.samples[0].points) > 0 and len(a.observed) > 1
                for p in decoded.proximities:
                    assert len(p.distances_m) > 0 and p.min_distance_m <= min(p.distances_m) + 1e-9
            if schema.name == "sitecap.FrameVerdicts":
                for v in decoded.verdicts:
                    if v.phase == 3 and v.body_region:
                        regions[v.body_region] = regions.get(v.body_region, 0) + 1
                        assert v.force_n > 0 and v.force_limit_n > 0
            if schema.name == "sitecap.FramePoses":
                for p in decoded.poses:
                    assert len(p.joints_3d) == 17 and len(p.keypoints_2d) == 17
                    poses += 1
            if schema.name == "foxglove.ImageAnnotations":
                overlay["boxes_and_zones"] += len(decoded.points)
                overlay["texts"] += len(decoded.texts)
            if schema.name == "foxglove.SceneUpdate":
                for e in decoded.entities:
                    scene["cylinders"] += len(e.cylinders)
                    scene["zone_rings"] += len(e.lines)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    run = metadata.get("sitecap.run", {})
    print(json.dumps({
        "counts": counts,
        "schemas": schemas,
        "rectification": statuses,
        "failures": failures,
        "trajectories": trajectories,
        "phase3_regions": regions,
        "poses": poses,
        "overlay": overlay,
        "scene": scene,
        "provenance": {k: run.get(k) for k in
                       ["git_commit", "sitecap_version", "pipeline_sha256", "detector",
                        "onnxruntime_version", "intra_op_threads", "frame_batch",
                        "tracks_from", "keypoints_from", "predict", "pose"]},
    }))


if __name__ == "__main__":
    main(sys.argv[1])
