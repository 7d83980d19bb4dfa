# Sourced by the training scripts (train_default.sh, train_real.sh, ablation.sh): a frozen
# copy of the binaries (a rebuild while a run trains does not change the running recipe)
# and the synthetic towns every recipe trains, selects and scores on.

# freeze_binaries DIR: copies the tools and the libraries they link into DIR once (with
# DIR/commit: the code they were built from), and
# points RCVC_BIN and LD_LIBRARY_PATH at them (the frozen tools' RUNPATH yields to it).
freeze_binaries() {
  local dir="$1"
  if [ ! -x "$dir/rcvc_train" ]; then
    rm -rf "$dir.tmp" && mkdir -p "$dir.tmp/lib"
    cp "$RCVC_WS/devel/lib/rcvc_depth/"{rcvc_train,rcvc_eval,rcvc_synth,rcvc_info} "$dir.tmp/"
    cp "$RCVC_WS/devel/lib/"librcvc_depth_core.so "$dir.tmp/lib/"
    for lib in cloud ros; do  # linked by some builds of the tools
      [ ! -f "$RCVC_WS/devel/lib/librcvc_depth_$lib.so" ] ||
        cp "$RCVC_WS/devel/lib/librcvc_depth_$lib.so" "$dir.tmp/lib/"
    done
    # The code they were built from: the commit, and whether the tree differed from it.
    echo "$(git -C "$RCVC_ROOT" rev-parse HEAD)$(git -C "$RCVC_ROOT" diff --quiet HEAD -- . ':!docs' ||
      echo ' with changes')" > "$dir.tmp/commit"
    rm -rf "$dir" && mv "$dir.tmp" "$dir"
  fi
  RCVC_BIN="$(cd "$dir" && pwd)"
  export RCVC_BIN
  export LD_LIBRARY_PATH="$RCVC_BIN/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
}

# synth OUT FLAGS...: renders a town with rcvc_synth unless OUT already holds it.
synth() {
  local out="$1"
  shift
  [ -f "$out/splits/synthetic/test_files.txt" ] || "$RCVC_BIN/rcvc_synth" --out "$out" "$@"
}

# The three towns (docs/training.md): training (seed 1), validation / checkpoint
# selection (seed 7), and a town no run trains or selects on (seed 11).
render_towns() {
  synth build/data/synth --drives 14 --test-drives 2 --frames 200 --seed 1
  synth build/data/val --drives 1 --test-drives 1 --frames 60 --seed 7
  synth build/data/unseen --drives 2 --test-drives 2 --frames 100 --seed 11
}

# kitti_object_abs_rel MODEL on|off JSON: rcvc_eval's abs_rel of MODEL on the three KITTI
# frames with LiDAR (../shared/data/real/kitti_object, --crop none), median-scaled (on) or in
# metres (off), 4 decimals; the full figures in JSON. Binaries: RCVC_BIN or the workspace's.
kitti_object_abs_rel() {
  "${RCVC_BIN:-$RCVC_WS/devel/lib/rcvc_depth}/rcvc_eval" --model "$1" --gt kitti-object \
    --data "$RCVC_ROOT/../shared/data/real/kitti_object" --crop none --median-scaling "$2" \
    --threads "${RCVC_THREADS:-2}" --json "$3" > /dev/null 2>&1
  /usr/bin/python3 -c "import json,sys; print('%.4f' % json.load(open(sys.argv[1]))['subsets']['all']['abs_rel'])" "$3"
}
