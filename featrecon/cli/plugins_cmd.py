"""``featrecon plugins``: list registered features and datasets with their origin."""
from featrecon.features import FeatureContext, FeatureExtractor
from featrecon.plugins import load_plugins

NAME = "plugins"
HELP = "list registered feature extractors and datasets, with the distribution that registered them"


def add_arguments(p):
    pass


def _describe(entry) -> tuple:
    """(channels, stride, trainable) from metadata, else by building with default options."""
    md = entry.metadata
    if all(k in md for k in ("channels", "stride", "trainable")):
        return md["channels"], md["stride"], md["trainable"]
    try:
        fx = entry.factory({}, FeatureContext())
        if isinstance(fx, FeatureExtractor):
            return fx.channels, fx.stride, fx.trainable
    except Exception:  # needs options (e.g. a weights file): show what metadata gives
        pass
    return md.get("channels", "?"), md.get("stride", "?"), md.get("trainable", "?")


def run(args) -> int:
    plugins = load_plugins(warn=False)
    rows = [("feature", "channels", "stride", "trainable", "distribution", "description")]
    for e in plugins.features.entries():
        c, s, t = _describe(e)
        rows.append((e.name, str(c), str(s), "yes" if t is True else "no" if t is False else str(t),
                     e.source, e.metadata.get("description", "")))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]) - 1)]
    for r in rows:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths)) + "  " + r[-1])
    print()
    print("datasets: " + (", ".join(f"{e.name} ({e.source})" for e in plugins.datasets.entries()) or "none"))
    for f in plugins.failures:
        print(f"failed: {f}")
    return 1 if plugins.failures else 0
