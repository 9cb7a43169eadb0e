#!/usr/bin/env bash
# Runs the README's result commands one after another (pinned to one core by the caller, e.g.
# `taskset -c 1 bash results/sweep.sh results/sweep.txt`), and copies each command's small result
# files into results/<name>/ with the command line, wall time and peak RSS (command.txt).
# Each line of the list is "<name> <command...>"; a name whose command.txt exists is skipped, and
# a command reruns only the work its run directory lacks, so an interrupted sweep resumes.
set -u
list=${1:-results/sweep.txt}
export HF_HUB_OFFLINE=1
while read -r name cmd; do
  [ -z "$name" ] || [ "${name:0:1}" = "#" ] && continue
  out=results/$name
  [ -f "$out/command.txt" ] && continue
  run_dir=$(sed -n 's/.*--run-dir \([^ ]*\).*/\1/p' <<<"$cmd")
  mkdir -p "$out"
  echo "[sweep] $(date +%T) $name: $cmd" >&2
  start=$(date +%s)
  if /usr/bin/time -v -o "$out/.time" $cmd --no-progress > "$out/stdout.txt" 2> "$out/.stderr"; then
    end=$(date +%s)
    for f in results.json results.csv summary.md figure.png; do
      [ -f "$run_dir/$f" ] && cp "$run_dir/$f" "$out/$f"
    done
    rss=$(sed -n 's/.*Maximum resident set size (kbytes): //p' "$out/.time")
    printf '%s\nwall %d s\npeak RSS %.2f GiB\nmachine %s\n' "$cmd" $((end - start)) "$(echo "$rss / 1048576" | bc -l)" \
      "$(lscpu | sed -n 's/^Model name: *//p'), cores $(taskset -cp $$ | sed 's/.*: //') of $(nproc --all)" > "$out/command.txt"
    rm -f "$out/.time"; tail -n 20 "$out/.stderr" > "$out/stderr_tail.txt"; rm -f "$out/.stderr"
    echo "[sweep] $(date +%T) $name done in $((end - start)) s" >&2
  else
    echo "[sweep] $(date +%T) $name FAILED (see $out/.stderr)" >&2
  fi
done < "$list"
