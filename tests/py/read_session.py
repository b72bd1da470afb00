"""Independent read-back of a sitecap file with the PyPI `mcap` reader and
`mcap-protobuf-support`: every message is decoded from the schema stored in the file
(no sitecap code involved). Prints one JSON summary on stdout; exits non-zero on any error."""
import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(path):
    counts = {}
    schemas = {}
    images = 0
    image_formats = set()
    info = None
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schemas[channel.topic] = schema.name
            if schema.name == "foxglove.CompressedImage":
                assert len(decoded.data) > 0, "empty image"
                assert decoded.frame_id, "image without frame_id"
                image_formats.add(decoded.format)
                stamp = decoded.timestamp.seconds * 1_000_000_000 + decoded.timestamp.nanos
                assert stamp == message.log_time, (stamp, message.log_time)
                images += 1
            if schema.name == "sitecap.SessionInfo":
                info = {
                    "site_id": decoded.site_id,
                    "cameras": [c.name for c in decoded.cameras],
                    "classes": {c.name: c.action_radius_m for c in decoded.classes},
                    "reference_objects": {r.name: r.width_m for r in decoded.reference_objects},
                }
        summary = reader.get_summary()
    print(json.dumps({
        "counts": counts,
        "schemas": schemas,
        "images": images,
        "image_formats": sorted(image_formats),
        "info": info,
        "statistics_messages": summary.statistics.message_count if summary and summary.statistics else None,
    }))


if __name__ == "__main__":
    main(sys.argv[1])
