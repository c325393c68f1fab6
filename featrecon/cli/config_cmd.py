"""``featrecon config show [CONFIG]`` prints the resolved configuration as YAML;
``featrecon config list`` lists the configs and suites that ship with the package."""
from featrecon.config import PACKAGED_CONFIGS, dump_yaml, load_config, packaged_configs

NAME = "config"
HELP = "show the resolved configuration (defaults <- YAML <- --set), or list the packaged configs"
EXAMPLE = "featrecon config show baseline --set train.steps=1000"


def add_arguments(p):
    p.add_argument("action", choices=["show", "list"],
                   help="'show': print the resolved config; 'list': the packaged configs and suites")
    p.add_argument("config", nargs="?", default=None,
                   help="YAML file or packaged name, e.g. baseline (default: built-in defaults)")


def _first_line(path) -> str:
    for line in path.read_text().splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
    return ""


def run(args) -> int:
    if args.action == "list":
        for kind, title, flag in (("config", "configs", "--config"), ("suite", "ablation suites", "--suite")):
            entries = packaged_configs(kind)
            print(f"{title} ({flag} NAME):")
            width = max(len(n) for n in entries)
            for name, path in entries.items():
                rel = path.relative_to(PACKAGED_CONFIGS)
                print(f"  {name.ljust(width)}  configs/{rel}  {_first_line(path)}")
        return 0
    cfg = load_config(args.config, args.overrides)
    print(dump_yaml(cfg), end="")
    return 0
