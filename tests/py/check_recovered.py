"""Validates a recovered MCAP file with the PyPI `mcap` reader and checks that its messages
are a prefix of the original's: same topics, times and bytes, in the same order.
Usage: check_recovered.py RECOVERED ORIGINAL. Prints the number of messages kept."""
import sys

from mcap.reader import make_reader


def messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        # Read in file order, without relying on indexes the recovered file may rebuild.
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            yield (channel.topic, schema.name if schema else "", message.log_time, message.data)


def main(recovered, original):
    orig = messages(original)
    n = 0
    for got in messages(recovered):
        want = next(orig, None)
        if want != got:
            sys.exit(f"message {n} of {recovered} differs from the original's: {got[:3]} vs {want[:3] if want else None}")
        n += 1
    # The recovered file must also be fully valid when read through its summary and index.
    with open(recovered, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        indexed = sum(1 for _ in reader.iter_messages())
    if summary is None or summary.statistics is None:
        sys.exit("recovered file has no summary")
    if indexed != n or summary.statistics.message_count != n:
        sys.exit(f"indexed read gives {indexed}, statistics {summary.statistics.message_count}, linear {n}")
    print(n)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
