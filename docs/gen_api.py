"""Generate the API reference at build time (mkdocs-gen-files): one page per package of hil and sdff.

Every module found on disk gets a ``::: module`` block, so a module added or moved by anyone
appears in the reference without an edit here.
"""

from __future__ import annotations

from pathlib import Path

import mkdocs_gen_files

ROOT = Path(__file__).resolve().parents[1]

nav: list[str] = []
for top in ("sdff", "hil"):
    packages: dict[str, list[str]] = {}
    for path in sorted((ROOT / top).rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__main__" or any(p.startswith("_") and p != "__init__" for p in parts):
            continue
        if parts[-1] == "__init__":
            parts = parts[:-1]
            pkg = ".".join(parts)
        else:
            pkg = ".".join(parts[:-1])
        if "cli" in parts:  # the commands are documented in the CLI reference
            continue
        if parts[:2] == ["hil", "models"]:  # machine folders: data and hooks, documented by their READMEs
            continue
        packages.setdefault(pkg, []).append(".".join(parts))
    for pkg, modules in sorted(packages.items(), key=lambda kv: (kv[0] != top, kv[0])):
        nav.append(f"* [{pkg}]({pkg}.md)")
        with mkdocs_gen_files.open(f"reference/api/{pkg}.md", "w") as f:
            f.write(f"# `{pkg}`\n\n")
            for m in modules:
                f.write(f"::: {m}\n\n")

# the API section's order in the navigation (mkdocs-literate-nav): each package, then its subpackages
with mkdocs_gen_files.open("reference/api/SUMMARY.md", "w") as f:
    f.write("\n".join(nav) + "\n")
