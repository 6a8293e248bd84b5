#!/usr/bin/env python3
"""Write a dependency-only copy of a Cargo workspace (the Dockerfile's planner stage).

Usage: cargo metadata --no-deps --format-version 1 | cargo_skeleton.py <workspace root> <out dir>

The copy holds every member's Cargo.toml, Cargo.lock, .cargo/config.toml and
rust-toolchain files, and one stub file per build target (lib, bin, test,
bench, example, build script) at the path cargo metadata gives for it.
Building it compiles exactly the registry dependencies of the real tree, so
the Docker layer that does so stays cached until a manifest or the lock file
changes, whatever the source layout (src/ or crates/*): the paths come from
cargo, not from this script.
"""
import json
import os
import shutil
import sys

# Files outside the members' manifests that change what cargo resolves or builds.
ROOT_FILES = ["Cargo.toml", "Cargo.lock", ".cargo/config.toml", ".cargo/config", "rust-toolchain", "rust-toolchain.toml"]

# Library kinds get an empty file; every other target needs a main to link.
LIB_KINDS = {"lib", "rlib", "dylib", "cdylib", "staticlib", "proc-macro"}


def stub_for(kinds):
    return "" if LIB_KINDS.intersection(kinds) else "fn main() {}\n"


def main():
    root, out = os.path.abspath(sys.argv[1]), os.path.abspath(sys.argv[2])
    meta = json.load(sys.stdin)
    copied = set()

    def copy(path):
        rel = os.path.relpath(path, root)
        if rel.startswith(".."):
            raise SystemExit(f"{path} is outside the workspace {root}")
        dest = os.path.join(out, rel)
        os.makedirs(os.path.dirname(dest), exist_ok=True)
        shutil.copy2(path, dest)
        copied.add(rel)

    for name in ROOT_FILES:
        if os.path.isfile(os.path.join(root, name)):
            copy(os.path.join(root, name))
    members = set(meta["workspace_members"])
    for pkg in meta["packages"]:
        if pkg["id"] not in members:
            continue
        copy(pkg["manifest_path"])
        for target in pkg["targets"]:
            rel = os.path.relpath(target["src_path"], root)
            dest = os.path.join(out, rel)
            os.makedirs(os.path.dirname(dest), exist_ok=True)
            with open(dest, "w") as f:
                f.write(stub_for(target["kind"]))
            copied.add(rel)
    for rel in sorted(copied):
        print(rel)


if __name__ == "__main__":
    main()
