"""Do two composition-matrix JSONs hold the same counts in every cell (clean successes and each
violation)? One-off, for best_of_run_s19.md:

    python docs/results/composition/best_of_run_cmp_s19.py NEW.json docs/results/composition/penalty30_6M_seed_0_order_auto.json
"""

import json
import sys

a, b = (json.load(open(path)) for path in sys.argv[1:3])
ca = {tuple(c["names"]): c["cascade"] for c in a["cells"]}
cb = {tuple(c["names"]): c["cascade"] for c in b["cells"]}
counts = lambda c: (c["clean_success"]["count"], {n: v["count"] for n, v in c["violations"].items()})  # noqa: E731
diff = [k for k in ca if k not in cb or counts(ca[k]) != counts(cb[k])]
print(f"{len(ca)} cells; differ: {diff}")
