#!/usr/bin/env bash
# Collects the firmware's measured figures: flash and static RAM (arm-none-eabi-size),
# the absence of a heap (arm-none-eabi-nm), and the instruction counts and stack
# high-water marks the firmware prints under QEMU (SysTick under -icount, stack painting).
#
#   firmware/scripts/measure.sh            shipped data: sizes of every binary, the
#                                          `measure` run, the shipped controller alone
#   firmware/scripts/measure.sh --budget   also the memory-budget sweep: models with
#                                          m in {64,128,200,350,600}, frozen mean-only,
#                                          mean+variance and online learning, each built for
#                                          the 192 KiB (m4) and if needed the 1 MiB (m7) link
#                                          map, sizes + QEMU runs; and opt-level s versus 3
#   ... --budget --update                  also rewrites the tables in ../memory-budget.md
#
# Output: parseable lines on stdout and markdown tables in firmware/target/measure/.
# Needs: qemu-system-arm, binutils-arm-none-eabi, the thumbv7em-none-eabihf target,
# flip-link; --budget also builds the host generator (host-sim example) for the models.
set -euo pipefail

# The host generator (--budget) builds in $HOST_TARGET_DIR, or $CARGO_TARGET_DIR, or the
# main workspace's target/; the firmware always builds in firmware/target (its ELF paths
# below depend on it), so CARGO_TARGET_DIR must not leak into the firmware builds.
host_target="${HOST_TARGET_DIR:-${CARGO_TARGET_DIR:-}}"
unset CARGO_TARGET_DIR RUSTFLAGS CARGO_ENCODED_RUSTFLAGS
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
repo="$(cd "$here/.." && pwd)"
cd "$here"
out="$here/target/measure"
mkdir -p "$out"
budget=0
update=0
for a in "$@"; do
  case "$a" in
    --budget) budget=1 ;;
    --update) update=1 ;;
    *) echo "usage: $0 [--budget [--update]]" >&2; exit 2 ;;
  esac
done

# With FIRMWARE_DATA_DIR set (a directory `octo firmware-data` wrote), the figures are of its
# controllers; --budget (and so --update, which needs it) refuses it.
data_dir="${FIRMWARE_DATA_DIR:-$here/data}"
which="shipped"
if [ -n "${FIRMWARE_DATA_DIR:-}" ]; then
  which="given (FIRMWARE_DATA_DIR=$FIRMWARE_DATA_DIR)"
  if [ ! -f "$data_dir/model-opi.gptd" ]; then
    echo "error: FIRMWARE_DATA_DIR=$FIRMWARE_DATA_DIR has no model-opi.gptd: give the directory \`octo firmware-data --out\` wrote" >&2
    exit 2
  fi
  if [ "$budget" = 1 ]; then
    # The sweep makes its own models (and its learner replays the given stream): not a
    # measurement of the given controllers.
    echo "error: --budget measures synthetic models of every size, not FIRMWARE_DATA_DIR's; unset it" >&2
    exit 2
  fi
fi

for tool in qemu-system-arm arm-none-eabi-size arm-none-eabi-nm flip-link; do
  command -v "$tool" >/dev/null || {
    echo "error: $tool not found (apt-get install qemu-system-arm binutils-arm-none-eabi; cargo install flip-link)" >&2
    exit 1
  }
done

elf() { echo "$here/target/thumbv7em-none-eabihf/release/$1"; }

# "text data bss" of an ELF.
sizes() { arm-none-eabi-size "$1" | awk 'NR==2 {print $1, $2, $3}'; }

# Value of key=... in a measure line.
field() { sed -n "s/.*[[:space:]]$2=\([^[:space:]]*\).*/\1/p" <<<"$1" | head -1; }

# Fails if the ELF contains an allocator (there must be no heap).
no_heap() {
  if arm-none-eabi-nm -C "$1" | grep -Eq '__rust_alloc|__rg_alloc|__rust_no_alloc_shim|alloc::alloc'; then
    echo "error: $1 links an allocator" >&2
    return 1
  fi
}

run_bin() { # run_bin BIN (env already set): prints the firmware's measure lines
  cargo run -q --release --bin "$1" 2>&1 | grep -E '^(measure|error)' || true
}

echo "# $which data: sizes of every binary (opt-level from Cargo.toml)"
cargo build -q --release --bins
echo "| binary | text | data | bss | flash (text+data) | static RAM (data+bss) |" > "$out/sizes.md"
echo "|---|---:|---:|---:|---:|---:|" >> "$out/sizes.md"
for b in decide learn measure budget_frozen budget_variance budget_learn; do
  read -r t d s < <(sizes "$(elf $b)")
  no_heap "$(elf $b)"
  echo "size binary=$b text=$t data=$d bss=$s flash=$((t + d)) ram=$((d + s))"
  echo "| \`$b\` | $t | $d | $s | $((t + d)) | $((d + s)) |" >> "$out/sizes.md"
done
echo "heap none (no allocator symbol in any binary)"

echo "# $which data: measure run"
run_bin measure | tee "$out/measure.txt"
if grep -q '^error' "$out/measure.txt"; then exit 1; fi
{ echo '```text'; cat "$out/measure.txt"; echo '```'; } > "$out/measure.md"

# The state-value controller on its own (no test inputs in flash): budget_frozen built with
# the controller's model in place of the benchmark model.
ship="$here/target/measure/shipped-data"
mkdir -p "$ship"
cp "$data_dir/model-opi.gptd" "$ship/bench-opi.gptd"
FIRMWARE_DATA_DIR="$ship" cargo build -q --release --bin budget_frozen
read -r t d s < <(sizes "$(elf budget_frozen)")
line="$(export FIRMWARE_DATA_DIR="$ship"; run_bin budget_frozen)"
echo "$line"
echo "size binary=shipped_controller text=$t data=$d bss=$s flash=$((t + d)) ram=$((d + s))"
echo "| $which state-value controller alone (\`budget_frozen\` + model-opi.gptd, m = $(field "$line" m)) | $t | $d | $s | $((t + d)) | $((d + s)) |" >> "$out/sizes.md"
cargo build -q --release --bins # back to the shipped build
cat "$out/sizes.md"

[ "$budget" = 1 ] || exit 0

echo "# memory-budget sweep"
models="$here/target/budget/data"
(cd "$repo" && ${host_target:+env CARGO_TARGET_DIR="$host_target"} cargo run -q --release -p host-sim --example synthetic_firmware_data -- --budget "$models")

# build_for BIN TAG ENV...: tries the m4 map, then m7; prints "map text data bss", or
# "none" and the linker's overflow message for each map.
build_for() {
  local bin="$1" tag="$2"; shift 2
  local map log
  for map in m4 m7; do
    log="$out/build-$bin-$map-$tag.log"
    if env "$@" FIRMWARE_LINK_MAP=$map cargo build -q --release --bin "$bin" >"$log" 2>&1; then
      read -r t d s < <(sizes "$(elf "$bin")")
      echo "$map $t $d $s"
      return 0
    fi
    grep -oE "section '[^']+' will not fit in region '[^']+': overflowed by [0-9]+ bytes" "$log" | head -1 >"$out/fail-$bin-$map-$tag.txt" || true
  done
  echo "none m4: $(cat "$out/fail-$bin-m4-$tag.txt"); m7: $(cat "$out/fail-$bin-m7-$tag.txt")"
}

fits() { # fits MAP -> the classes it fits
  case "$1" in
    m4) echo "yes | yes" ;;
    m7) echo "**no** (does not link) | yes" ;;
    *) echo "**no** (does not link) | **no** (does not link)" ;;
  esac
}

table="$out/budget.md"
rm -f "$out/budget-fail.txt" "$out"/fail-*.txt
echo "| config | m | link map | linker (rust-lld via flip-link) |" > "$out/link-failures.md"
echo "|---|---:|---|---|" >> "$out/link-failures.md"
{
  echo "| config | m | model / learner bytes | flash (text+data) | static RAM (data+bss) | stack: per call / whole run | instructions | 192 KiB M4 (1 MiB flash) | 1 MiB M7 (2 MiB flash) |"
  echo "|---|---:|---:|---:|---:|---:|---:|---|---|"
} > "$table"
for m in 64 128 200 350 600; do
  for cfg in frozen variance learn; do
    if [ "$cfg" = learn ]; then
      res="$(build_for budget_learn "m$m" FIRMWARE_LEARN_M=$m)"
      envs=(FIRMWARE_LEARN_M=$m)
      bin=budget_learn
    else
      res="$(build_for budget_$cfg "m$m" FIRMWARE_DATA_DIR="$models/m$m")"
      envs=(FIRMWARE_DATA_DIR="$models/m$m")
      bin=budget_$cfg
    fi
    read -r map t d s _ <<<"$res"
    # Every map this configuration did not fit, with the linker's own words.
    for f in "$out"/fail-"$bin"-m4-"m$m".txt "$out"/fail-"$bin"-m7-"m$m".txt; do
      [ -s "$f" ] || continue
      fmap="$(basename "$f" | cut -d- -f3)"
      [ "$fmap" = m4 ] && [ "$map" = m4 ] && continue
      [ "$fmap" = m7 ] && [ "$map" != none ] && continue
      echo "| $cfg | $m | $fmap | $(cat "$f") |" >> "$out/link-failures.md"
    done
    if [ "$map" = none ]; then
      echo "budget config=$cfg m=$m link=none $res"
      # Sizes of a build that does not link: the section sizes the linker reported.
      msg="${res#none }"
      # The learner's size by the storage formula plus the Learner's own 1160 bytes (exact
      # for every M that links); a model's size is its file's.
      if [ "$cfg" = learn ]; then
        bytes="learner $(( 4 * (m * 88 + m * (m + 1) + 8 * m) + 2 * m + 1160 )) (formula)"
      else
        bytes="model $(stat -c %s "$models/m$m/bench-opi$([ "$cfg" = variance ] && echo -var).gptd")"
      fi
      echo "| $cfg | $m | $bytes | — | — | — | — | $(fits none) |" >> "$table"
      echo "budget-fail config=$cfg m=$m $msg" >> "$out/budget-fail.txt"
      continue
    fi
    line="$(export "${envs[@]}" FIRMWARE_LINK_MAP=$map; run_bin $bin)"
    echo "$line map=$map text=$t data=$d bss=$s"
    if [ "$cfg" = learn ]; then
      bytes="learner $(field "$line" learner_bytes)"
      instr="$(field "$line" instructions_full_mean) per step at m = M"
    elif [ "$cfg" = variance ]; then
      bytes="model $(field "$line" model_bytes)"
      instr="$(field "$line" instructions_mean) + $(field "$line" variance_instructions_mean) variance"
    else
      bytes="model $(field "$line" model_bytes)"
      instr="$(field "$line" instructions_mean) per decision"
    fi
    echo "| $cfg | $m | $bytes | $((t + d)) | $((d + s)) | $(field "$line" stack_bytes) / $(field "$line" high_water_bytes) | $instr | $(fits $map) |" >> "$table"
  done
done
cat "$table"
cat "$out/link-failures.md"

echo "# opt-level s versus 3 (shipped data)"
opt="$out/opt-level.md"
{
  echo "| opt-level | \`measure\` text | state-value decision m=200 (\`budget_frozen\`) | GPSARSA decision (shipped model) | learning step M=64 (mean / at m = M) | \`budget_frozen\` flash (m=200 model 71972 B) |"
  echo "|---|---:|---:|---:|---:|---:|"
} > "$opt"
for level in s 3; do
  export CARGO_PROFILE_RELEASE_OPT_LEVEL=$level
  cargo build -q --release --bins
  read -r t _ _ < <(sizes "$(elf measure)")
  read -r ft fd _ < <(sizes "$(elf budget_frozen)")
  txt="$(run_bin measure)"
  bench="$(run_bin budget_frozen)"
  sarsa="$(grep 'model=sarsa ' <<<"$txt")"
  learn="$(grep '^measure learn' <<<"$txt")"
  echo "opt-level=$level text=$t $bench"
  echo "| $level | $t | $(field "$bench" instructions_mean) | $(field "$sarsa" instructions_mean) | $(field "$learn" instructions_mean) / $(field "$learn" instructions_full_mean) | $((ft + fd)) |" >> "$opt"
done
unset CARGO_PROFILE_RELEASE_OPT_LEVEL
cargo build -q --release --bins # leave the default build in place
cat "$opt"

if [ "$update" = 1 ]; then
  python3 - "$repo/memory-budget.md" "$out" <<'PY'
import sys, pathlib, re
doc, out = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
text = doc.read_text()
for name in ["sizes", "measure", "budget", "link-failures", "opt-level"]:
    body = (out / f"{name}.md").read_text().rstrip("\n")
    pat = re.compile(rf"(<!-- BEGIN {name} -->\n).*?(<!-- END {name} -->)", re.S)
    if not pat.search(text):
        sys.exit(f"memory-budget.md has no {name} markers")
    text = pat.sub(lambda m: m.group(1) + body + "\n" + m.group(2), text)
doc.write_text(text)
print(f"updated {doc}")
PY
fi
