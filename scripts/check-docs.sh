#!/usr/bin/env bash
# Checks the project's own documentation (run by scripts/test.sh):
# 1. nothing cites the design notes that lived outside the repository (the
#    shared design folder beside a checkout, and its four notes by name);
# 2. every citation of a doc section, `docs/NAME.md §N` (or `NAME.md §N`
#    inside docs/), names a file in docs/ that exists and a section
#    `## N.` it has;
# 3. every relative Markdown link in README.md, docs/ and assets/ points
#    to a file that exists.
set -euo pipefail
cd "$(dirname "$0")/.."
fail=0
old='\.\./shared|ALGORITHMS\.md|ARCHITECTURE\.md|CONVENTIONS\.md|SETUP-NOTE[S]'
if hits=$(grep -rnE "$old" --exclude-dir=target --exclude-dir=.git --exclude-dir=fuzz \
    --exclude=check-docs.sh . 2>/dev/null); then
  echo "check-docs: citations of notes outside the repository (use docs/):" >&2
  echo "$hits" >&2
  fail=1
fi
python3 - <<'PY' || fail=1
import os, re, sys
root = "."
skip = {"target", ".git", "out", "data-cache", "node_modules"}
cite = re.compile(r"(?:docs/)?([a-z-]+)\.md\s*(?:§|#)\s*([0-9]+)")
link = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
bad = []
sections = {}
def sections_of(name):
    if name not in sections:
        path = os.path.join("docs", name + ".md")
        if not os.path.isfile(path):
            sections[name] = None
        else:
            text = open(path, encoding="utf-8").read()
            sections[name] = set(re.findall(r"^##+ ([0-9]+)\.", text, re.M))
    return sections[name]
for dirpath, dirs, files in os.walk(root):
    dirs[:] = [d for d in dirs if d not in skip]
    for f in files:
        if not f.endswith((".rs", ".md", ".glsl", ".comp", ".sh", ".py", ".toml")):
            continue
        path = os.path.join(dirpath, f)
        if path.endswith("check-docs.sh"):
            continue
        try:
            text = open(path, encoding="utf-8").read()
        except UnicodeDecodeError:
            continue
        # A citation may wrap a comment line: join lines, drop comment marks.
        flat = re.sub(r"\n\s*(//[!/]?|#|\*)?\s*", " ", text)
        for m in cite.finditer(flat):
            name, sec = m.group(1), m.group(2)
            in_docs = m.group(0).startswith("docs/") or dirpath.endswith("docs")
            if not in_docs:
                continue
            have = sections_of(name)
            if have is None:
                bad.append(f"{path}: cites docs/{name}.md, which does not exist")
            elif sec not in have:
                bad.append(f"{path}: cites docs/{name}.md §{sec}, which has no section {sec}")
        if f.endswith(".md"):
            for m in link.finditer(text):
                target = m.group(1)
                if re.match(r"^[a-z]+:", target):
                    continue
                full = os.path.normpath(os.path.join(dirpath, target))
                if not os.path.exists(full):
                    bad.append(f"{path}: links {target}, which does not exist")
for b in sorted(set(bad)):
    print("check-docs:", b, file=sys.stderr)
sys.exit(1 if bad else 0)
PY
if [ "$fail" -ne 0 ]; then
  exit 1
fi
echo "check-docs: ok" >&2
