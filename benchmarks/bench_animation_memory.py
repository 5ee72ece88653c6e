"""Memory over a long animation render: RSS after every frame of a time series
(tools/animation_memory.py records it in this process).

    .venv313/bin/python benchmarks/bench_animation_memory.py [--frames 100] [--count 50000]
        [--resolution 96 72] [--json out.json]

Prints RSS per frame and the growth from frame 10 to the last frame (the first frames build
programs and fill the frame cache); writes the numbers to benchmarks/out/animation_memory.csv.
"""
import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
sys.path.insert(0, str(ROOT / "benchmarks"))
import animation_memory  # noqa: E402
from harness import header, write_csv  # noqa: E402,I001


def main():
    ap = animation_memory.arguments(argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter))
    args = ap.parse_args()
    print(header())
    result = animation_memory.record(args)
    animation_memory.print_table(args, result)
    write_csv("animation_memory.csv", [{"frame": k, "rss_mib": round(m, 2), "seconds": round(t, 3)}
                                       for k, (m, t) in enumerate(zip(result["rss_mib"], result["seconds"]), start=1)])


if __name__ == "__main__":
    main()
