"""GRLoc / APR over seed pairs (stdlib only).

Reads pairs.csv (one row per GRLoc/APR pair trained alike, same seed, both scored on the
test photos) and prints, for all pairs, pairs with epochs >= 6 and pairs with epochs == 2:
n, the median and the geometric mean of the ratio GRLoc / APR (translation t, rotation R), a
95 % interval for the geometric mean (Student t on the log ratios, quantiles from a table),
how many pairs GRLoc wins (ratio < 1), how many ratios are <= 0.5 (the aim), and a two-sided
exact sign test (binomial, p = 1/2; ties dropped).

The pairs are not independent: many share shards, a fit or a network (one GRLoc against
several APR settings, seeds on one shard set), so the intervals and p-values are approximate
and on the optimistic side.

    python3 scripts/analysis/pairs.py [pairs.csv] [--markdown OUT.md]

Checked by the trainer's test the_seed_pair_script_matches_a_hand_computation
(trainer/src/ablate/mod.rs)."""
import csv, importlib.util, math, os, statistics as st, sys

# fmt_p: p at two significant digits, as the ablation tables (a small p must not print as 0.00);
# loaded as cross-machine.py loads it (the file name has a hyphen).
_spec = importlib.util.spec_from_file_location("a", os.path.join(os.path.dirname(os.path.abspath(__file__)), "ablation-seeds.py"))
_a = importlib.util.module_from_spec(_spec); _spec.loader.exec_module(_a)
fmt_p = _a.fmt_p

# two-sided 95 % Student t quantiles by degrees of freedom; between entries the next lower
# df is used (conservative), beyond 120 the normal 1.960
T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306,
        9: 2.262, 10: 2.228, 11: 2.201, 12: 2.179, 13: 2.160, 14: 2.145, 15: 2.131, 16: 2.120,
        17: 2.110, 18: 2.101, 19: 2.093, 20: 2.086, 21: 2.080, 22: 2.074, 23: 2.069, 24: 2.064,
        25: 2.060, 26: 2.056, 27: 2.052, 28: 2.048, 29: 2.045, 30: 2.042, 35: 2.030, 40: 2.021,
        50: 2.009, 60: 2.000, 80: 1.990, 100: 1.984, 120: 1.980}


def tq(df):
    return 1.960 if df > 120 else T975[max(k for k in T975 if k <= df)]


def sign_p(k, n):
    """Two-sided exact sign test: k wins out of n non-tied pairs."""
    if n == 0:
        return 1.0
    m = min(k, n - k)
    return min(1.0, 2 * sum(math.comb(n, j) for j in range(m + 1)) / 2 ** n)


def stats(ratios):
    n = len(ratios)
    logs = [math.log(r) for r in ratios]
    gm = math.exp(st.mean(logs))
    half = tq(n - 1) * st.stdev(logs) / math.sqrt(n) if n > 1 else float("nan")
    wins = sum(r < 1 for r in ratios)
    nt = sum(r != 1 for r in ratios)
    return dict(med=st.median(ratios), gm=gm, lo=math.exp(math.log(gm) - half),
                hi=math.exp(math.log(gm) + half), wins=wins, aim=sum(r <= 0.5 for r in ratios),
                p=sign_p(wins, nt))


def main():
    args = sys.argv[1:]
    md = None
    if "--markdown" in args:
        i = args.index("--markdown")
        md = args[i + 1]
        del args[i:i + 2]
    path = args[0] if args else os.path.join(os.path.dirname(os.path.abspath(__file__)), "pairs.csv")
    rows = list(csv.DictReader(open(path, newline="")))
    for r in rows:
        r["rt"] = float(r["grloc_t_cm"]) / float(r["apr_t_cm"])
        r["rr"] = float(r["grloc_r_deg"]) / float(r["apr_r_deg"])
    groups = [("all", rows), ("epochs >= 6", [r for r in rows if int(r["epochs"]) >= 6]),
              ("epochs == 2", [r for r in rows if int(r["epochs"]) == 2])]
    head = ("| pairs | n | median t / R | geo. mean t / R | 95 % CI t | 95 % CI R "
            "| GRLoc better t / R | <= 0.5 t / R | sign test p t / R |")
    summary = [head, "|" + "---|" * 9]
    for name, g in groups:
        if not g:
            continue
        t, rr = stats([r["rt"] for r in g]), stats([r["rr"] for r in g])
        summary.append(f"| {name} | {len(g)} | {t['med']:.2f} / {rr['med']:.2f} | {t['gm']:.2f} / "
                       f"{rr['gm']:.2f} | {t['lo']:.2f}-{t['hi']:.2f} | {rr['lo']:.2f}-{rr['hi']:.2f} | "
                       f"{t['wins']} / {rr['wins']} | {t['aim']} / {rr['aim']} | {fmt_p(t['p'])} / {fmt_p(rr['p'])} |")
    print("\n".join(summary))
    if md:
        out = ["| session | setting | seed | epochs | GRLoc cm / deg | APR cm / deg | GRLoc / APR t / R |",
               "|---|---|---|---|---|---|---|"]
        for r in rows:
            out.append(f"| {r['session']} | {r['setting']} | {r['seed']} | {r['epochs']} | "
                       f"{r['grloc_t_cm']} / {r['grloc_r_deg']} | {r['apr_t_cm']} / {r['apr_r_deg']} | "
                       f"{r['rt']:.2f} / {r['rr']:.2f} |")
        with open(md, "w") as f:
            f.write("\n".join(out + [""] + summary) + "\n")


if __name__ == "__main__":
    main()
