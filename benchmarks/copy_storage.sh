# Sourced by benchmarks/table1.sh and benchmarks/ant_v4.sh: copy_storage WORK COMMITTED copies the
# working SQLite storage to its committed file consistently (sqlite's backup, then a rename), so
# that a run stopped mid-copy leaves the old committed file whole.
copy_storage() {
  "$BIN/python" -c 'import sqlite3, sys
src, dst = sqlite3.connect(sys.argv[1]), sqlite3.connect(sys.argv[2] + ".tmp")
src.backup(dst); dst.close(); src.close()' "$1" "$2"
  mv "$2.tmp" "$2"
}
