"""``featrecon plugins``: list registered features, datasets, loss terms, commands, training tasks and config
sections with their origin."""
from featrecon.commands import SHADOWED, resolve_command
from featrecon.plugins import plugin_context

NAME = "plugins"
TAKES_SET = False  # --set is refused: nothing here reads the config
HELP = ("list registered feature extractors, datasets, loss terms, commands, training tasks and config sections, "
        "with the distribution that registered them")
EXAMPLE = "featrecon plugins"


def add_arguments(p):
    pass


def _describe(entry) -> tuple:
    """(channels, stride, trainable) from metadata, else by building with default options."""
    # lazy: keeps featrecon --help free of torch (a feature is built only to be described)
    from featrecon.features import FeatureContext, FeatureExtractor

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


def _command_row(entry, shadowed: bool = False) -> tuple[tuple, bool]:
    """((name, distribution, help text or why the command line skips it), skipped)."""
    obj, problem = (None, SHADOWED) if shadowed else resolve_command(entry)
    text = f"(skipped: {problem})" if problem else str(entry.metadata.get("help", obj.HELP))
    return (entry.name, entry.source, " ".join(text.split())), problem is not None


def _print_table(rows) -> None:
    """Columns padded to their widest value; the last column (free text) unpadded."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]) - 1)]
    for r in rows:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths)) + "  " + r[-1])


def _print_described(kind: str, entries) -> None:
    """A table of name, distribution and description (or ``KINDs: none``), then a blank line."""
    if entries:
        _print_table([(kind, "distribution", "description"),
                      *((e.name, e.source, e.metadata.get("description", "")) for e in entries)])
    else:
        print(f"{kind}s: none")
    print()


def run(args) -> int:
    plugins = plugin_context()
    rows = [("feature", "channels", "stride", "trainable", "distribution", "description")]
    for e in plugins.features.entries():
        c, s, t = _describe(e)
        rows.append((e.name, str(c), str(s), "yes" if t is True else "no" if t is False else str(t),
                     e.source, e.metadata.get("description", "")))
    _print_table(rows)
    print()
    print("datasets: " + (", ".join(f"{e.name} ({e.source})" for e in plugins.datasets.entries()) or "none"))
    print()
    _print_described("loss term", plugins.loss_terms.entries())
    commands = [(e, False) for e in plugins.commands.entries()] + [(e, True) for e in plugins.commands.shadowed]
    skipped = False
    if commands:
        cmd_rows, flags = zip(*(_command_row(e, shadowed) for e, shadowed in commands))
        skipped = any(flags)  # the command line skips it (and warns): as worth a non-zero status as a failure
        _print_table([("command", "distribution", "description"), *cmd_rows])
    else:
        print("commands: none")
    print()
    _print_described("task", plugins.tasks.entries())
    print("config sections: " + (", ".join(f"{e.name} ({e.source})" for e in plugins.config_sections.entries())
                                 or "none"))
    for f in plugins.failures:
        print(f"failed: {f}")
    return 1 if plugins.failures or skipped else 0
