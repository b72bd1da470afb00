"""Prints a sitecap run's detections as JSON: {topic: [[{xyxy, score, class}, ...] per frame]}.

Read with the PyPI `mcap` reader and `mcap-protobuf-support` (the repository's venv), no
sitecap code, so the comparison does not trust sitecap to report its own output.

    .sitecap/venv/bin/python bench/ultralytics-parity/run_objects.py RUN.mcap
"""
import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(path):
    out = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _, decoded in reader.iter_decoded_messages():
            if schema.name != "sitecap.FrameObjects":
                continue
            frames = out.setdefault(channel.topic, {})
            dets = []
            for o in decoded.objects:
                b = o.box
                dets.append({"xyxy": [b.x, b.y, b.x + b.width, b.y + b.height],
                             "score": o.score, "class": o.class_name})
            frames[decoded.frame.frame_index] = dets
    json.dump({t: [fr[i] for i in sorted(fr)] for t, fr in out.items()}, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
