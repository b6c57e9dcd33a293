#!/usr/bin/env bash
# Install the Debian packages the test suite drives for real where they are missing: gcc
# compiles the C code generated from the latent equations, pdflatex (texlive-latex-base)
# compiles the exported LaTeX, Chromium renders the HTML report. Needs root or sudo; on a
# machine without apt-get it says what to install instead.
set -euo pipefail
missing=()
command -v gcc >/dev/null || missing+=(gcc)
command -v pdflatex >/dev/null || missing+=(texlive-latex-base)
command -v chromium >/dev/null || missing+=(chromium)
[ ${#missing[@]} -eq 0 ] && exit 0
if ! command -v apt-get >/dev/null; then
    echo "symctl tests need: ${missing[*]} (gcc, pdflatex and chromium); install them and rerun" >&2
    exit 1
fi
sudo=""
[ "$(id -u)" -ne 0 ] && sudo="sudo"
echo "installing ${missing[*]} ..." >&2
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends \
    "${missing[@]}" >/dev/null
