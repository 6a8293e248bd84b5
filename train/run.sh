#!/usr/bin/env bash
# End to end: samples -> IFST -> IFST-kept samples -> MDCNet -> ONNX export -> golden pairs.
#
#   train/run.sh                    # defaults below; env vars override
#   TRAIN_FRAMES=20 VAL_FRAMES=6 IFST_EPOCHS=1 MDC_EPOCHS=1 SAMPLES=/tmp/s CKPT=/tmp/s/ck MODELS=/tmp/s/m train/run.sh  # smoke run
#
# Seeds: train frames come from (split train, seed 1), val frames from (split val, seed 2).
# The test split is never used here (export-samples refuses it): it is for evaluation.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PY:-/root/.venvs/torch/bin/python}
S=${SAMPLES:-out/samples}
CK=${CKPT:-train/checkpoints}
MODELS=${MODELS:-models}
TRAIN_FRAMES=${TRAIN_FRAMES:-300}
VAL_FRAMES=${VAL_FRAMES:-60}
IFST_EPOCHS=${IFST_EPOCHS:-40}
# Share of the IFST items also cut on their box-derived mask (what real frames get from
# --masks-from-boxes; see models/README.md, "The real-frame figures").
DERIVED_SHARE=${DERIVED_SHARE:-0.5}
MDC_EPOCHS=${MDC_EPOCHS:-24}
# MDCNet's lidar depth per vertex: inverse-distance interpolation of its 4 nearest kept
# points with learned weights (not the nearest point alone), trained with an L1 location
# term (models/README.md, "MDCNet: an interpolating base and an L1 term").
MDC_CFG=${MDC_CFG:-'{"lidar_base": "interp"}'}
MDC_LOC_LOSS=${MDC_LOC_LOSS:-l1}
# The claim rule between a frame's instances when the MDCNet items are re-cut from IFST's kept
# points (export-samples --claim-radius-m; the service applies it at 0.3 m). The shipped
# MDCNet was cut without it (0): retrained on items cut with it, the same command reached val
# MAE 0.1382 m against the shipped weights' 0.1376 on those items, so the weights were kept
# (models/README.md, "Claims").
MDC_CLAIM_RADIUS_M=${MDC_CLAIM_RADIUS_M:-0}
# The caps the items are cut at: IFST at 1024 points per instance, MDCNet at 256 vertices
# (contract::Caps::DEFAULT, the offline tools' default; serve offers up to 1024 as time
# allows); given here so that a change of a default does not change what this reproduces. TRAIN_MDC_MAX_VERTICES may name
# several lattice caps ("256 512"): MDCNet's items are then cut once per cap and trained on
# together, the first cap's val items choosing the best epoch and the others scored beside it.
# The shipped weights serve raised caps (serve --mdc-max-vertices, --density-budget-ms; README
# "Raised caps") without that: a 16-epoch run on 256 + 512 came out 0-2 % better than them on
# val at 256-1024 vertices and moved the test and real-frame figures both ways, so they were
# kept (models/README.md, "Training at the raised caps").
CAPS=(--ifst-max-points "${TRAIN_IFST_MAX_POINTS:-1024}")
read -r -a MDC_CAPS <<< "${TRAIN_MDC_MAX_VERTICES:-256}"
JOBS=${JOBS:-0}
BIN=target/release/wysiwyd

mkdir -p "$S"
t0=$(date +%s)
stamp() { echo "[run.sh $(( $(date +%s) - t0 ))s] $*"; }

stamp "release build"
cargo build --release --bin wysiwyd

stamp "frames: $TRAIN_FRAMES train (split train, seed 1), $VAL_FRAMES val (split val, seed 2)"
# Generated once into $S/synth_*; an existing folder with the same frame count is reused.
gen() { # split seed frames dir
  if [ -f "$4/synth.json" ] && grep -q "\"frames\": $3," "$4/synth.json" && grep -q "\"seed\": $2," "$4/synth.json"; then
    echo "reusing $4"
  else
    rm -rf "$4"; $BIN synth --split "$1" --seed "$2" --frames "$3" --jobs "$JOBS" --out "$4"
  fi
}
gen train 1 "$TRAIN_FRAMES" "$S/synth_train"
gen val 2 "$VAL_FRAMES" "$S/synth_val"

stamp "samples with truth-kept points (IFST items: also $DERIVED_SHARE of them on box-derived masks)"
cut_samples() { # data out [extra args]
  local data=$1 out=$2; shift 2
  $BIN export-samples --data "$data" --out "$out" "${CAPS[@]}" "$@" > "$out.log" 2>&1 || { cat "$out.log"; exit 1; }
  tail -n 1 "$out.log"
}
cut_samples "$S/synth_train" "$S/train" --mdc-max-vertices 256 --derived-share "$DERIVED_SHARE"
cut_samples "$S/synth_val" "$S/val" --mdc-max-vertices 256 --derived-share "$DERIVED_SHARE"

stamp "IFST (eq. 10)"
$PY train/train.py --stage ifst --train "$S/train" --val "$S/val" --ckpt "$CK" --epochs "$IFST_EPOCHS" --lr 3e-3 --max-cost 8192 --max-b 128

stamp "export IFST, then re-cut the MDCNet items from IFST-kept points (paper V-A)"
$PY train/export.py --weights-ifst "$CK/ifst.pt" --out "$S/models" > /dev/null
MDC_TRAIN=() MDC_VAL=()
for v in "${MDC_CAPS[@]}"; do
  # One cap keeps the folder names the shipped weights' metadata records (train_ifst, val_ifst).
  sfx=$([ "${#MDC_CAPS[@]}" -gt 1 ] && echo "_$v" || true)
  for split in train val; do
    cut_samples "$S/synth_$split" "$S/${split}_ifst$sfx" --mdc-max-vertices "$v" --ifst "$S/models/ifst.onnx" \
      --claim-radius-m "$MDC_CLAIM_RADIUS_M"
  done
  MDC_TRAIN+=("$S/train_ifst$sfx") MDC_VAL+=("$S/val_ifst$sfx")
done
grep -h "mIoU" "${MDC_TRAIN[0]}.log" "${MDC_VAL[0]}.log" || true
join() { local IFS=,; echo "$*"; }

stamp "MDCNet (eq. 11), items at ${MDC_CAPS[*]} vertices"
$PY train/train.py --stage mdcnet --train "$(join "${MDC_TRAIN[@]}")" --val "${MDC_VAL[0]}" \
  --val-extra "$(join "${MDC_VAL[@]:1}")" --ckpt "$CK" --epochs "$MDC_EPOCHS" --lr 3e-3 --max-cost 4096 --max-b 64 \
  --cfg "$MDC_CFG" --loc-loss "$MDC_LOC_LOSS"

stamp "export both models to $MODELS/ and regenerate the golden pairs"
$PY train/export.py --weights-ifst "$CK/ifst.pt" --weights-mdcnet "$CK/mdcnet.pt" --out "$MODELS"
$PY train/make_golden.py --weights-ifst "$CK/ifst.pt" --weights-mdcnet "$CK/mdcnet.pt" --models "$MODELS"

stamp "reference-frame sizes (cut at the service's default caps) and latency (ORT, intra-op threads 2)"
$BIN export-samples --reference --out "$S/reference" > "$S/reference.log" 2>&1
head -n 14 "$S/reference.log"
$PY train/bench_ref.py --samples "$S/reference" --models "$MODELS" --reps 20
stamp "done"
