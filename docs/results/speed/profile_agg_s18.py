"""Sum a py-spy raw (collapsed-stack) profile by function: each function's inclusive share of the
samples (counted once a stack), then each leaf's own share.

    python docs/results/speed/profile_agg_s18.py sync64.txt
"""

import collections
import re
import sys


def name(frame: str) -> str:
    """'f (path:line)' -> 'f (path)'."""
    return re.sub(r":\d+\)", ")", frame)


def main() -> None:
    inclusive: collections.Counter[str] = collections.Counter()
    own: collections.Counter[str] = collections.Counter()
    total = 0
    with open(sys.argv[1]) as f:
        for line in f:
            stack, count = line.rsplit(" ", 1)
            n = int(count)
            total += n
            frames = [name(x) for x in stack.split(";")]
            for frame in set(frames):
                inclusive[frame] += n
            own[frames[-1]] += n
    print("total samples", total)
    print("--- inclusive")
    for frame, n in inclusive.most_common(60):
        print(f"{n / total:6.1%} {frame[:150]}")
    print("--- self")
    for frame, n in own.most_common(25):
        print(f"{n / total:6.1%} {frame[:150]}")


if __name__ == "__main__":
    main()
