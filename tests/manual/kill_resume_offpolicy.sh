#!/bin/bash
# A check run by hand (not by pytest): `kill -9` and Ctrl-C (SIGINT) in the middle of a tiny
# replay study, then the same command: the same evals.csv as an uninterrupted run.
#   bash tests/manual/kill_resume_offpolicy.sh   (from the clone, its environment active; ~3 min)
set -u
D=$(mktemp -d)
A=(--agent sac --task pendulum --steps 3000 --eval-every 500 --seeds 2 --learning-starts 500 --quiet)
# SIGINT reaches Python as Ctrl-C only if it is not ignored (a non-interactive shell's background jobs ignore it).
RUN=(python -c 'import signal, runpy, sys; signal.signal(signal.SIGINT, signal.default_int_handler); sys.argv = ["experiments", *sys.argv[1:]]; runpy.run_module("experiments", run_name="__main__", alter_sys=True)' offpolicy run "${A[@]}")
chunks() { python -c 'import sys; from flax import serialization; print(serialization.msgpack_restore(open(sys.argv[1], "rb").read())["chunks"])' "$1/checkpoint.msgpack" 2>/dev/null || echo 0; }
"${RUN[@]}" --out $D/whole > /dev/null
for sig in KILL INT; do
  ( exec "${RUN[@]}" --out $D/cut_$sig > /dev/null 2>$D/cut_$sig.err ) & P=$!
  until [ "$(chunks $D/cut_$sig)" -ge 2 ]; do sleep 0.5; done
  kill -$sig $P; wait $P; rc=$?
  echo "SIG$sig: exit $rc at chunk $(chunks $D/cut_$sig) of 6; no evals.csv: $([ -f $D/cut_$sig/evals.csv ] && echo no || echo yes); stderr: $(tail -c 150 $D/cut_$sig.err | tr '\n' ' ')"
  pgrep -f "cut_$sig" > /dev/null && echo "a process still runs!"
  "${RUN[@]}" --out $D/cut_$sig > /dev/null
  cmp $D/whole/evals.csv $D/cut_$sig/evals.csv && echo "SIG$sig: resumed evals.csv identical to the uninterrupted run's ($(wc -l < $D/whole/evals.csv) lines)"
done
