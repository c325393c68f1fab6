"""``featrecon config show [CFG.yaml]``: print the resolved configuration as YAML."""
from featrecon.config import dump_yaml, load_config

NAME = "config"
HELP = "show the resolved configuration (defaults <- YAML <- --set)"


EXAMPLE = "featrecon config --config configs/rows/temporal.yaml --set train.steps=1000"
def add_arguments(p):
    p.add_argument("action", choices=["show"], help="'show': print the resolved config")
    p.add_argument("config", nargs="?", default=None, help="YAML config file (default: built-in defaults)")


def run(args) -> int:
    cfg = load_config(args.config, args.overrides)
    print(dump_yaml(cfg), end="")
    return 0
