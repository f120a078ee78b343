#!/usr/bin/env bash
# Checks a normal (non-editable) install, as users get it: builds the wheel from the files git
# tracks, installs it with all extras into a fresh virtual environment (pinned by
# constraints.txt), and runs `arcpro demo` from a temporary folder outside the repository.
# Fails on a non-zero exit, on a missing output, or when anything is imported from the checkout
# instead of the installed wheel.
#
#   bash scripts/check_wheel.sh            # PYTHON=python3.11 by default
#   KEEP=1 bash scripts/check_wheel.sh     # keep the temporary folder for a look afterwards
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3

WORK=$(mktemp -d "${TMPDIR:-/tmp}/arcpro-wheel-check.XXXXXX")
if [ "${KEEP:-0}" = 1 ]; then
  echo "[wheel] keeping $WORK"
else
  trap 'rm -rf "$WORK"' EXIT
fi
fail() { echo "[wheel] FAILED: $*" >&2; exit 1; }

# 1. The sources as a commit would have them (tracked and new unignored files), so that nothing
#    left in build/ or an egg-info of the checkout can slip into the wheel.
echo "[wheel] copying the sources"
mkdir -p "$WORK/src"
git ls-files -z --cached --others --exclude-standard \
  | while IFS= read -r -d '' f; do [ -e "$f" ] && printf '%s\0' "$f"; done \
  | tar --null -T - -cf - | tar -xf - -C "$WORK/src"

echo "[wheel] creating a fresh virtual environment"
"$PY" -m venv "$WORK/venv"
VPY="$WORK/venv/bin/python"

echo "[wheel] building the wheel"
"$VPY" -m pip wheel -q --no-deps -w "$WORK/dist" "$WORK/src"
WHEEL=$(ls "$WORK"/dist/arcpro_geo-*.whl)
[ -f "$WHEEL" ] || fail "no wheel was built"

echo "[wheel] installing $(basename "$WHEEL")[all] (pinned by constraints.txt)"
"$VPY" -m pip install -q -c "$REPO/constraints.txt" "$WHEEL[all]"

# 2. From a folder outside the checkout, with nothing of the checkout on the path.
RUN="$WORK/run"
mkdir -p "$RUN"
cd "$RUN"
export PYTHONNOUSERSITE=1
unset PYTHONPATH
where=$("$VPY" -c "import arcpro_geo, arcpro_geo.processing, arcpro_geo.export; print(arcpro_geo.__file__, arcpro_geo.processing.__file__, arcpro_geo.export.__file__)")
case "$where" in
  *"$REPO"*) fail "arcpro_geo is imported from the checkout, not the wheel: $where" ;;
esac

echo "[wheel] arcpro demo --out demo (in $RUN)"
code=0
"$WORK/venv/bin/arcpro" demo --out demo --quiet || code=$?
[ "$code" = 0 ] || fail "arcpro demo exited with $code"

echo "[wheel] arcpro qgis-plugin --out plugin (the plugin's sources from the installed package)"
code=0
"$WORK/venv/bin/arcpro" qgis-plugin --out plugin >/dev/null || code=$?
[ "$code" = 0 ] || fail "arcpro qgis-plugin exited with $code"
"$VPY" - "$RUN/plugin/arcpro_qgis.zip" "$WORK/venv" <<'EOF'
import sys, zipfile
from pathlib import Path

z = zipfile.ZipFile(sys.argv[1])
names = set(z.namelist())
want = {f"arcpro_qgis/{n}" for n in ("__init__.py", "metadata.txt", "icon.svg", "provider.py", "algorithms.py",
                                     "arcpro_cli.py", "plugin.py", "arcpro_install.txt")}
if want - names:
    sys.exit(f"[wheel] FAILED: the plugin zip lacks {sorted(want - names)}")
recorded = Path(z.read("arcpro_qgis/arcpro_install.txt").decode().strip())
if Path(sys.argv[2]).resolve() not in recorded.resolve().parents:
    sys.exit(f"[wheel] FAILED: the plugin records {recorded}, not the wheel's arcpro")
print(f"[wheel] plugin zip ok: {len(names)} files, runs {recorded}")
EOF

# 3. Every output the run reports, and the shipped model from the installed package.
"$VPY" - "$RUN/demo/run" "$WORK/venv" <<'EOF'
import json, sys
from pathlib import Path

run, venv = Path(sys.argv[1]), Path(sys.argv[2]).resolve()
missing = [n for n in ("programs.jsonl", "report.json", "demo_accuracy.json", "manifest.sqlite") if not (run / n).is_file()]
if missing:
    sys.exit(f"[wheel] FAILED: missing in {run}: {', '.join(missing)}")
report = json.loads((run / "report.json").read_text())
outputs = report.get("outputs") or {}
if not outputs:
    sys.exit("[wheel] FAILED: report.json lists no outputs")
absent = {k: p for k, p in outputs.items() if not Path(p).exists() or (Path(p).is_file() and Path(p).stat().st_size == 0)}
if absent:
    sys.exit(f"[wheel] FAILED: outputs missing or empty: {absent}")
model = Path(report["model"]["path"]).resolve()
if venv not in model.parents:
    sys.exit(f"[wheel] FAILED: the run used {model}, not the model shipped in the wheel")
counts = report["counts"]
if not counts.get("ok"):
    sys.exit(f"[wheel] FAILED: no building reconstructed: {counts}")
print(f"[wheel] ok: {sum(counts.values())} buildings {counts}, outputs {sorted(outputs)}, model {model.name}")
EOF
