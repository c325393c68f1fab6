"""Test helper: an installed-looking distribution whose entry points the plugin loader finds."""
import textwrap


def fake_distribution(root, dist, version, entry_points, modules):
    """Write ``<dist>-<version>.dist-info`` (METADATA, entry_points.txt in group ``featrecon``) and
    the modules ``{name: source}`` under ``root``; put ``root`` on PYTHONPATH to install it."""
    info = root / f"{dist}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    (info / "entry_points.txt").write_text(
        "[featrecon]\n" + "".join(f"{k} = {v}\n" for k, v in entry_points.items()))
    for name, src in modules.items():
        (root / f"{name}.py").write_text(textwrap.dedent(src))
