import sys, collections, re
path, *keys = sys.argv[1:]
tot = collections.Counter(); incl = collections.Counter(); N = 0
for line in open(path):
    stack, n = line.rsplit(" ", 1); n = int(n); N += n
    frames = stack.split(";")
    seen = set()
    for f in frames:
        name = re.sub(r" \(.*?:\d+\)", lambda m: m.group(0).split(":")[0] + ")", f)
        if name not in seen:
            incl[name] += n; seen.add(name)
    leaf = re.sub(r":\d+\)", ")", frames[-1]); tot[leaf] += n
print("total samples", N)
print("--- inclusive")
for k, v in incl.most_common(60):
    print(f"{v/N:6.1%} {k[:150]}")
print("--- self")
for k, v in tot.most_common(25):
    print(f"{v/N:6.1%} {k[:150]}")
