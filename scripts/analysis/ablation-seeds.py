"""Each ablation row against GRLoc over its seeds (stdlib only).

Reads the ablation.json that `trainer ablate --seeds ...` writes and prints, per row: its
seeds, the mean median error (translation cm, rotation deg) and sd, the difference of its mean
from GRLoc's, how many of the seeds both rows share the row beats GRLoc at (same seed: same
data order and initialisation stream), and a two-sided exact permutation p-value of the
difference of means (every split of the pooled seed medians into two groups of the rows'
sizes; unpaired, so it asks only whether the seed medians of the two rows could be one
population).

The smallest p a permutation test can give is 2 / C(m + n, m) for m seeds against as many
(the split that swaps the two groups is as extreme as the observed one) and 1 / C(m + n, m)
otherwise: 0.10 for 3 seeds against 3, 0.029 for 3 against 4 and for 4 against 4, 0.008 for 5
against 5: with three seeds a row against three, no difference can reach 5 %.

The ratio column is the row's mean over the base's, with a 95 % percentile bootstrap interval
(each row's seeds resampled with replacement, apart, 10000 times, seeded so that it repeats):
it says how far the data let a ratio lie from what was measured, such as the paper's <= 0.5x.
With five to eight seeds a row it is rough: percentile intervals from so few values tend to be
too narrow (GRLoc / APR in translation at thirty epochs, six seeds against seven: 0.82-0.98
here, 0.79-1.00 by the delta method with Welch's t), so read it for distances such as 0.5
against 0.9, not for a borderline. A row of fewer than MIN_BOOTSTRAP_SEEDS seeds gets the
ratio alone.

The spread column asks whether a row's seeds spread as GRLoc's do (Brown-Forsythe: the same
permutation test on each seed's absolute deviation from its row's median). The train s column
is the mean of the seeds' training seconds, for comparisons at equal time.

Several tables can be read as one, each with a tag appended to its row labels
(`FILE:TAG`), and any row can be the base (`--base LABEL`): rows trained for twenty epochs
against the ten-epoch ones, say:

    python3 scripts/analysis/ablation-seeds.py [ablation.json[:TAG] ...] [--base LABEL] [--markdown OUT.md]

The trainer's tests run it on a table `trainer ablate` wrote (trainer/src/ablate/mod.rs,
the_analysis_scripts_read_the_table_and_agree_with_the_crate): change a column there too."""
import itertools, json, math, random, statistics as st, sys

BASE = "GRLoc"
BOOTSTRAP_RESAMPLES = 10000
BOOTSTRAP_SEED = 0
# Two seeds resample to three distinct means: no interval worth printing.
MIN_BOOTSTRAP_SEEDS = 3


def perm_p(a, b):
    """Two-sided exact permutation p of |mean(a) - mean(b)| (a float tolerance counts ties)."""
    pooled = a + b
    observed = abs(st.mean(a) - st.mean(b))
    hits = total = 0
    for idx in itertools.combinations(range(len(pooled)), len(a)):
        chosen = set(idx)
        x = [pooled[i] for i in idx]
        y = [pooled[i] for i in range(len(pooled)) if i not in chosen]
        total += 1
        hits += abs(st.mean(x) - st.mean(y)) >= observed - 1e-9
    return hits / total


def spread_p(a, b):
    """Brown-Forsythe: whether two rows' seeds spread alike, as the permutation p of the mean
    absolute deviations from each row's own median (robust to a row's outlying seed)."""
    dev = lambda xs: [abs(x - st.median(xs)) for x in xs]
    return perm_p(dev(a), dev(b))


def ratio_ci(a, b, level=0.95):
    """mean(a) / mean(b) with its percentile bootstrap interval (a and b resampled apart)."""
    rng = random.Random(BOOTSTRAP_SEED)
    ratios = sorted(st.mean(rng.choices(a, k=len(a))) / st.mean(rng.choices(b, k=len(b)))
                    for _ in range(BOOTSTRAP_RESAMPLES))
    tail = (1 - level) / 2
    lo = ratios[int(tail * BOOTSTRAP_RESAMPLES)]
    hi = ratios[min(int((1 - tail) * BOOTSTRAP_RESAMPLES), BOOTSTRAP_RESAMPLES - 1)]
    return st.mean(a) / st.mean(b), lo, hi


def fmt_ratio(a, b):
    if min(len(a), len(b)) < MIN_BOOTSTRAP_SEEDS:
        return f"{st.mean(a) / st.mean(b):.2f}"
    r, lo, hi = ratio_ci(a, b)
    return f"{r:.2f} ({lo:.2f}-{hi:.2f})"


def fmt_p(p):
    """Two significant digits and at least two decimals, as `trainer ablate` writes p
    (0.61, 0.016, 0.00033): a floor such as 1 / 3003 must not print as 0."""
    decimals = max(2, 1 - math.floor(math.log10(p))) if p > 0 else 2
    return f"{p:.{decimals}f}"


def add_table(spec, rows):
    """Adds `FILE` or `FILE:TAG` to `rows`: {label [+ " " + TAG]: {seed: (cm, deg, train s)}}."""
    path, _, tag = spec.partition(":")
    try:
        with open(path) as f:
            table = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        sys.exit(f"{path}: cannot read an ablation table ({e})")
    if "settings" in table:  # written by `trainer ablate` since session 47
        s = table["settings"]
        print(f"{path}{' (' + tag + ')' if tag else ''}: {s['epochs']} epochs, batch {s['batch_size']}, backbone {s['backbone']}, shards {s['shards']}", file=sys.stderr)
    for r in table["rows"]:
        label = f"{r['label']} {tag}" if tag else r["label"]
        seeds = rows.setdefault(label, {})
        if r["seed"] in seeds:
            sys.exit(f"{path}: row {label!r} seed {r['seed']} is in two tables: give them tags (FILE:TAG)")
        seeds[r["seed"]] = (r["median_t_cm"], r["median_r_deg"], r.get("train_seconds", math.nan))


def table(rows, base_label=BASE):
    if base_label not in rows:
        sys.exit(f"no row {base_label!r} to compare against; rows: {', '.join(sorted(rows))}")
    base = rows[base_label]
    out = [f"| row | seeds | mean cm (sd) | mean deg (sd) | train s | - {base_label} cm / deg | / {base_label} cm / deg (95 % bootstrap) | beats {base_label} cm / deg (shared seeds) | perm p cm / deg | min p | spread p cm / deg |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    order = sorted(rows, key=lambda k: (k != base_label, st.mean(v[0] for v in rows[k].values())))
    for label in order:
        seeds = rows[label]
        t = [v[0] for v in seeds.values()]
        r = [v[1] for v in seeds.values()]
        secs = st.mean(v[2] for v in seeds.values())
        sd = lambda xs: f"{st.stdev(xs):.2f}" if len(xs) > 1 else "-"
        line = (f"| {label} | {','.join(map(str, sorted(seeds)))} | {st.mean(t):.2f} ({sd(t)}) | {st.mean(r):.2f} ({sd(r)}) |"
                f" {'-' if math.isnan(secs) else f'{secs:.0f}'} |")
        if label == base_label:
            out.append(line + " | | | | | |")
            continue
        bt = [v[0] for v in base.values()]
        br = [v[1] for v in base.values()]
        shared = sorted(set(seeds) & set(base))
        wins_t = sum(seeds[s][0] < base[s][0] for s in shared)
        wins_r = sum(seeds[s][1] < base[s][1] for s in shared)
        min_p = (2 if len(t) == len(bt) else 1) / math.comb(len(t) + len(bt), len(t))
        line += (f" {st.mean(t) - st.mean(bt):+.2f} / {st.mean(r) - st.mean(br):+.2f} |"
                 f" {fmt_ratio(t, bt)} / {fmt_ratio(r, br)} |"
                 f" {wins_t} / {wins_r} of {len(shared)} |"
                 f" {fmt_p(perm_p(t, bt))} / {fmt_p(perm_p(r, br))} | {fmt_p(min(min_p, 1))} |"
                 f" {fmt_p(spread_p(t, bt))} / {fmt_p(spread_p(r, br))} |")
        out.append(line)
    return "\n".join(out)


def main(argv):
    options = {"--base": BASE, "--markdown": None}
    specs = []
    it = iter(argv)
    for a in it:
        if a in options:
            options[a] = next(it, None)
            if options[a] is None:
                sys.exit(f"{a} needs a value")
        elif a.startswith("--"):
            sys.exit(f"unknown option {a}: --base LABEL, --markdown OUT.md")
        else:
            specs.append(a)
    rows = {}
    for spec in specs or ["runs/nowb-b/ablate/ablation.json"]:
        add_table(spec, rows)
    text = table(rows, options["--base"])
    print(text)
    if options["--markdown"]:
        open(options["--markdown"], "w").write(text + "\n")


if __name__ == "__main__":
    main(sys.argv[1:])
