#!/usr/bin/env python3
"""What admission saw and what became of each frame, from a server log.

    RUST_LOG=info,wysiwyd::admission=debug wysiwyd serve --log-format json ... 2>server.log
    scripts/admission_report.py server.log [--last-seconds 60] [--json report.json]

Reads the `frame admission` events (one per frame that reached admission,
one per call refused at its headers before its body was read, decision
`refuse_unread`, frame id `(unread)`, and one per call the frame limits
refused, decision `refuse_too_many_frames` or
`refuse_too_many_on_connection`, with no forecast, logged as -1;
`crates/wysiwyd-core/src/infer/admission_event.rs`) and prints:

- how the frames ended, by admission's decision;
- the forecast's error (actual over raw forecast, served frames), by the
  number of admitted frames already in flight when the frame was admitted
  and by the number admitted while it ran: the first is what the forecast
  models, the second is what it cannot know;
- how many frames were in flight when frames were refused;
- the share of the time with no admitted frame in flight.

`scripts/overload.sh` runs it when ADMISSION_LOG=1. Standard library only.
"""

import argparse
import bisect
import collections
import json
import sys


def events(path):
    out = []
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            if '"frame admission"' not in line:
                continue
            try:
                fields = json.loads(line)["fields"]
            except (ValueError, KeyError):
                continue
            if fields.get("message") == "frame admission":
                out.append(fields)
    return out


def quantiles(values, qs=(0.1, 0.5, 0.9)):
    v = sorted(values)
    if not v:
        return [None for _ in qs]
    return [v[round(q * (len(v) - 1))] for q in qs]


def fmt(values):
    return " / ".join("-" if x is None else f"{x:.2f}" for x in values)


def report(ev):
    admitted = [e for e in ev if e["outcome"] != "refused"]
    refused = [e for e in ev if e["outcome"] == "refused"]
    priced = [e for e in refused if e["forecast_ms"] >= 0 and e["remaining_ms"] >= 0]
    served = [e for e in admitted if e["outcome"] == "served" and e["raw_ms"] > 0]
    # Admitted frames as intervals: [admitted, admitted + elapsed].
    spans = sorted((e["admitted_at_ms"], e["admitted_at_ms"] + e["elapsed_ms"]) for e in admitted)
    starts = [a for a, _ in spans]
    for e in served:
        a, b = e["admitted_at_ms"], e["admitted_at_ms"] + e["elapsed_ms"]
        e["later"] = bisect.bisect_left(starts, b) - bisect.bisect_right(starts, a)
    busy, cur = 0.0, None
    for a, b in spans:
        if cur is None or a > cur[1]:
            if cur is not None:
                busy += cur[1] - cur[0]
            cur = [a, b]
        else:
            cur[1] = max(cur[1], b)
    if cur is not None:
        busy += cur[1] - cur[0]
    first = min(e["admitted_at_ms"] for e in ev)
    end = max([b for _, b in spans] + [e["admitted_at_ms"] for e in refused])
    span = max(end - first, 1e-9)

    def by(key, rows, limit=8):
        groups = collections.defaultdict(list)
        for e in rows:
            groups[min(e[key], limit)].append(e["elapsed_ms"] / e["raw_ms"])
        return {k: {"frames": len(v), "ratio_p10_p50_p90": quantiles(v)} for k, v in sorted(groups.items())}

    return {
        "frames": len(ev),
        "seconds": span / 1000.0,
        "outcomes": dict(collections.Counter(f'{e["decision"]}/{e["outcome"]}' for e in ev)),
        "ratio_p10_p50_p90": quantiles([e["elapsed_ms"] / e["raw_ms"] for e in served]),
        "by_frames_ahead": by("frames_ahead", served),
        "by_admitted_while_running": by("later", served),
        "refused_frames_ahead": dict(sorted(collections.Counter(min(e["frames_ahead"], 8) for e in refused).items())),
        # Only the refusals admission priced: the frame limits' carry no forecast (-1).
        "refused_remaining_ms_p10_p50_p90": quantiles([e["remaining_ms"] for e in priced]),
        "refused_forecast_ms_p10_p50_p90": quantiles([e["forecast_ms"] for e in priced]),
        "no_frame_in_flight_share": 1.0 - busy / span,
    }


def print_report(r, out=sys.stdout):
    p = lambda *a: print(*a, file=out)
    p(f'{r["frames"]} frames over {r["seconds"]:.1f} s: ' + ", ".join(f"{k} {v}" for k, v in sorted(r["outcomes"].items())))
    p(f'served frames, actual / raw forecast (p10 / p50 / p90): {fmt(r["ratio_p10_p50_p90"])}')
    for title, key in (("frames in flight at admission", "by_frames_ahead"), ("frames admitted while it ran", "by_admitted_while_running")):
        p(f"  by {title} (8 = 8 or more):")
        for k, v in r[key].items():
            p(f'    {k:>2}: {v["frames"]:5d} frames, ratio {fmt(v["ratio_p10_p50_p90"])}')
    p("refused: frames in flight at the refusal: " + ", ".join(f"{k}: {v}" for k, v in r["refused_frames_ahead"].items()))
    p(f'refused by admission: time left {fmt(r["refused_remaining_ms_p10_p50_p90"])} ms, calibrated forecast {fmt(r["refused_forecast_ms_p10_p50_p90"])} ms (p10 / p50 / p90)')
    p(f'no admitted frame in flight: {100 * r["no_frame_in_flight_share"]:.1f} % of the time')


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log", help="a `wysiwyd serve --log-format json` log with wysiwyd::admission=debug")
    ap.add_argument("--last-seconds", type=float, help="only frames admitted in the log's last S seconds (the open loop)")
    ap.add_argument("--json", help="also write the report here")
    args = ap.parse_args()
    ev = events(args.log)
    if args.last_seconds and ev:
        t1 = max(e["admitted_at_ms"] for e in ev)
        ev = [e for e in ev if e["admitted_at_ms"] >= t1 - 1000 * args.last_seconds]
    if not ev:
        sys.exit(f"{args.log}: no `frame admission` events (run the server with --log-format json and RUST_LOG=info,wysiwyd::admission=debug)")
    r = report(ev)
    print_report(r)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(r, f, indent=2)


if __name__ == "__main__":
    main()
