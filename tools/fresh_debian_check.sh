#!/usr/bin/env bash
# Repeat README's install check on a fresh minimal Debian 12 (bookworm): debootstrap a root, clone this
# repository into it, run `make test` (and with --demo `make demo`) there as root, print a summary.
# Needs root and network access to a Debian mirror and PyPI; takes minutes (make demo: most of an hour).
#
# usage: sudo tools/fresh_debian_check.sh [--demo] [--skip-test] [--ref REF] [--mirror URL]
#                                         [--root DIR] [--keep] [--user]
#   --user        run make as a new user `dev` with passwordless sudo instead of as root
#   --demo        also run `make demo` (in a second clean clone in the same root)
#   --skip-test   do not run `make test` (e.g. with --demo, to time the demo alone)
#   --ref REF     commit or branch to check (default: HEAD of the checkout this script is in)
#   --mirror URL  Debian mirror (default: $SNOWCAL_DEBIAN_MIRROR, else the host's apt sources)
#   --root DIR    where to build the root (default: a new directory under /var/tmp); must not exist
#   --keep        keep the root afterwards (default: delete it)
# exit code: 0 if every step passed, 1 if a step failed, 2 for bad usage or a missing prerequisite.
set -uo pipefail
{ # the whole script is one block, read before it runs: editing this file cannot break a running check

SRC=$(cd "$(dirname "$0")/.." && pwd)
REF=HEAD
MIRROR=${SNOWCAL_DEBIAN_MIRROR:-}
ROOT=
KEEP=0
DEMO=0
TEST=1
AS_USER=0
SUITE=bookworm
INCLUDE=python3,python3-pip,python3-venv,git,make,ca-certificates

die() { echo "fresh_debian_check: $*" >&2; exit 2; }

while [ $# -gt 0 ]; do
  case "$1" in
    --demo) DEMO=1 ;;
    --skip-test) TEST=0 ;;
    --keep) KEEP=1 ;;
    --user) AS_USER=1 ;;
    --ref) REF=${2:?--ref needs a commit or branch}; shift ;;
    --mirror) MIRROR=${2:?--mirror needs a URL}; shift ;;
    --root) ROOT=${2:?--root needs a directory}; shift ;;
    -h|--help) sed -n '2,16p' "$0"; exit 0 ;;
    *) die "unknown argument '$1' (see --help)" ;;
  esac
  shift
done

[ "$(id -u)" = 0 ] || die "needs root (debootstrap, chroot, mount): run it with sudo"

# The mirror the host's own apt uses for the main bookworm suite (one-line or deb822 format).
host_mirror() {
  local f
  if [ -f /etc/apt/sources.list ]; then
    awk -v s="$SUITE" '$1 == "deb" { i = 2; if ($2 ~ /^\[/) while ($i !~ /\]$/) i++; if ($2 ~ /^\[/) i++;
      if ($(i + 1) == s) { print $i; exit } }' /etc/apt/sources.list
  fi
  for f in /etc/apt/sources.list.d/*.sources; do
    [ -f "$f" ] || continue
    awk -v s="$SUITE" 'BEGIN { RS = ""; FS = "\n" }
      { uris = ""; ok = 0; deb = 0; off = 0
        for (j = 1; j <= NF; j++) {
          if ($j ~ /^URIs:/) { uris = $j; sub(/^URIs:[ \t]*/, "", uris) }
          if ($j ~ /^Types:/ && $j ~ /[ \t]deb([ \t]|$)/) deb = 1
          if ($j ~ /^Enabled:[ \t]*no/) off = 1
          if ($j ~ /^Suites:/) { n = split($j, a, /[ \t]+/); for (k = 2; k <= n; k++) if (a[k] == s) ok = 1 } }
        if (deb && ok && !off && uris != "") { split(uris, u, /[ \t]+/); print u[1]; exit } }' "$f"
  done
}
if [ -z "$MIRROR" ]; then
  MIRROR=$(host_mirror | head -n 1)
  [ -n "$MIRROR" ] || die "no '$SUITE' mirror in /etc/apt/sources.list{,.d/*.sources}: pass --mirror URL or set SNOWCAL_DEBIAN_MIRROR"
fi

git() { command git -c safe.directory='*' "$@"; }
SHA=$(git -C "$SRC" rev-parse --verify "$REF^{commit}" 2>/dev/null) || die "--ref '$REF' is not a commit in $SRC"

if ! command -v debootstrap >/dev/null 2>&1; then
  echo "== installing debootstrap (apt-get)"
  DEBIAN_FRONTEND=noninteractive apt-get update -qq &&
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap || die "could not install debootstrap"
fi

if [ -z "$ROOT" ]; then
  ROOT=$(mktemp -d /var/tmp/snowcal-fresh.XXXXXX) || die "could not make a directory under /var/tmp"
  rmdir "$ROOT"
fi
[ -e "$ROOT" ] && die "--root $ROOT already exists: give a new directory"
ROOT=$(realpath -m "$ROOT")  # absolute, as /proc/PID/root shows it
LOGDIR="$ROOT.logs"
mkdir -p "$LOGDIR" || die "could not make $LOGDIR"

# Stop what still runs inside the root (make, pytest, LIGGGHTS) before unmounting: snowcal's CLI turns
# SIGTERM into an interrupt that a test run survives, so TERM first, then KILL.
stop_in_root() {
  local sig p r pids
  for sig in TERM KILL; do
    pids=()
    for p in /proc/[0-9]*; do
      r=$(readlink "$p/root" 2>/dev/null) || continue
      if [ "$r" = "$ROOT" ] || [ "${r#"$ROOT"/}" != "$r" ]; then pids+=("${p#/proc/}"); fi
    done
    [ ${#pids[@]} = 0 ] && return 0
    echo "fresh_debian_check: stopping ${#pids[@]} process(es) still running in $ROOT (SIG$sig)" >&2
    kill -s "$sig" "${pids[@]}" 2>/dev/null
    sleep 5
  done
}

MOUNTED=()
cleanup() {
  local i
  [ -d "$ROOT" ] && stop_in_root
  for ((i = ${#MOUNTED[@]} - 1; i >= 0; i--)); do
    umount -R "${MOUNTED[i]}" 2>/dev/null || umount -R -l "${MOUNTED[i]}" 2>/dev/null
  done
  MOUNTED=()
  if [ "$KEEP" = 0 ] && [ -d "$ROOT" ]; then
    if awk -v r="$ROOT/" 'index($2, r) == 1 { f = 1 } END { exit !f }' /proc/self/mounts; then
      echo "fresh_debian_check: something is still mounted under $ROOT; not deleting it" >&2
    else
      rm -rf --one-file-system "$ROOT"
    fi
  fi
}
trap cleanup EXIT

NAMES=(); RESULTS=(); TIMES=()
CURRENT=; CURRENT_T0=0
# Interrupted (Ctrl-C, kill): still print what ran, the running step marked as interrupted.
interrupted() {
  [ -n "$CURRENT" ] && { NAMES+=("$CURRENT"); RESULTS+=(interrupted); TIMES+=($(($(date +%s) - CURRENT_T0))); }
  summary interrupted
  exit 130
}
trap interrupted INT TERM
# step NAME COMMAND...: run it, log to $LOGDIR/NAME.log (tail on failure), record pass/fail and time.
step() {
  local name=$1; shift
  local log="$LOGDIR/${name// /-}.log" t0 t1 rc
  echo "== $name  (log: $log)"
  t0=$(date +%s)
  CURRENT=$name; CURRENT_T0=$t0
  "$@" >"$log" 2>&1
  rc=$?
  CURRENT=
  t1=$(date +%s)
  NAMES+=("$name"); TIMES+=($((t1 - t0)))
  if [ $rc = 0 ]; then RESULTS+=(pass); else RESULTS+=("FAIL($rc)"); tail -n 40 "$log"; fi
  return $rc
}

summary() {
  local i total=0
  echo
  echo "fresh Debian $SUITE check of $SHA (mirror $MIRROR)"
  printf '%-28s %-10s %10s\n' step result elapsed
  for i in "${!NAMES[@]}"; do
    printf '%-28s %-10s %7dm%02ds\n' "${NAMES[i]}" "${RESULTS[i]}" $((TIMES[i] / 60)) $((TIMES[i] % 60))
    total=$((total + TIMES[i]))
  done
  printf '%-28s %-10s %7dm%02ds\n' total "$1" $((total / 60)) $((total % 60))
  echo "logs: $LOGDIR"
}

finish() { summary "$1"; [ "$1" = pass ]; exit $?; }

mount_all() {
  mount -t proc proc "$ROOT/proc" && MOUNTED+=("$ROOT/proc") || return 1
  mount --rbind /sys "$ROOT/sys" && mount --make-rslave "$ROOT/sys" && MOUNTED+=("$ROOT/sys") || return 1
  mount --rbind /dev "$ROOT/dev" && mount --make-rslave "$ROOT/dev" && MOUNTED+=("$ROOT/dev") || return 1
  cp -L /etc/resolv.conf "$ROOT/etc/resolv.conf"
  echo "127.0.1.1 $(hostname)" >>"$ROOT/etc/hosts"  # the chroot shares the host's name (sudo looks it up)
  # The host's locally added CAs (e.g. a proxy's), so the root reaches PyPI and the mirror as the host does.
  if compgen -G "/usr/local/share/ca-certificates/*.crt" >/dev/null; then
    mkdir -p "$ROOT/usr/local/share/ca-certificates" &&
      cp /usr/local/share/ca-certificates/*.crt "$ROOT/usr/local/share/ca-certificates/" &&
      chroot "$ROOT" /usr/sbin/update-ca-certificates >/dev/null || return 1
  fi
}

HOMEDIR=/root
add_user() {  # a user `dev` with passwordless sudo, as a developer's own machine would have
  in_root 'apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq sudo' &&
    in_root 'useradd -m -s /bin/bash dev && echo "dev ALL=(ALL) NOPASSWD: ALL" >/etc/sudoers.d/dev &&
             chmod 440 /etc/sudoers.d/dev'
}

clone() {  # clone into the root from the repository's objects, then check out the commit to test
  local dest=$ROOT$HOMEDIR/$1
  git clone -q --no-local --no-checkout "$SRC" "$dest" || return 1
  git -C "$dest" cat-file -e "$SHA^{commit}" 2>/dev/null || git -C "$dest" fetch -q "$SRC" "$SHA" || return 1
  git -C "$dest" checkout -q --detach "$SHA" && git -C "$dest" log -1 --oneline || return 1
  [ "$AS_USER" = 0 ] || chroot "$ROOT" chown -R dev:dev "$HOMEDIR/$1"
}

# Inside the chroot: a clean environment as root's login would have it (no locale, no Python or pip
# settings of this shell); only the host's network settings (proxy, CA bundle) are passed on.
NETVARS=()
for v in http_proxy https_proxy no_proxy HTTP_PROXY HTTPS_PROXY NO_PROXY PIP_CERT REQUESTS_CA_BUNDLE SSL_CERT_FILE; do
  [ -n "${!v:-}" ] && NETVARS+=("$v=${!v}")
done
in_root() {
  chroot "$ROOT" /usr/bin/env -i HOME=/root USER=root LOGNAME=root TERM=dumb \
    PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin "${NETVARS[@]}" \
    /bin/bash -c "$1"
}
in_home() {  # run $1 in the checkout's home as the user that runs make (root, or dev with --user)
  [ "$AS_USER" = 0 ] && { in_root "$1"; return; }
  chroot --userspec=dev:dev "$ROOT" /usr/bin/env -i HOME=/home/dev USER=dev LOGNAME=dev TERM=dumb \
    PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin "${NETVARS[@]}" \
    /bin/bash -c "$1"
}

step debootstrap debootstrap --variant=minbase --include="$INCLUDE" "$SUITE" "$ROOT" "$MIRROR" || finish FAIL
mount_all || { NAMES+=(mount); RESULTS+=(FAIL); TIMES+=(0); finish FAIL; }
if [ "$AS_USER" = 1 ]; then
  HOMEDIR=/home/dev
  step add-user add_user || finish FAIL
fi
overall=pass
if [ "$TEST" = 1 ]; then
  step clone-test clone snowcal || finish FAIL
  step "make test" in_home "cd $HOMEDIR/snowcal && make test" || overall=FAIL
  step "make install again: no-op" in_home "cd $HOMEDIR/snowcal && make -q install" || overall=FAIL
fi
if [ "$DEMO" = 1 ]; then
  step clone-demo clone snowcal-demo || finish FAIL
  step "make demo" in_home "cd $HOMEDIR/snowcal-demo && make demo" || overall=FAIL
fi
finish "$overall"
}
