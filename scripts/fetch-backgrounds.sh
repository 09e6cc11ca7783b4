#!/usr/bin/env bash
# Photographs for training renders (`synth --backgrounds DIR`): Debian's mate-backgrounds
# (its nature photographs) and ukui-wallpapers, and scikit-image's sample photographs and
# textures (the PyPI wheel's skimage/data). Each image is scaled to at most 1280 px on its
# longer side (the renderer decodes a background for every frame) and written as JPEG under
# OUT (default runs/backgrounds, git-ignored), with SOURCES.md recording each package, its
# version and its licence text. Nothing here goes into the tree or into CI.
#
#   scripts/fetch-backgrounds.sh [OUT]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
out=${1:-$root/runs/backgrounds}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mkdir -p "$out"
# Pillow from Debian's python3 (the resize below)
if ! /usr/bin/python3 -c 'import PIL' 2>/dev/null; then
  export DEBIAN_FRONTEND=noninteractive
  (apt-get update -qq && apt-get install -y -qq python3-pil) || sudo sh -c 'apt-get update -qq && apt-get install -y -qq python3-pil'
fi
cd "$work"
apt-get download mate-backgrounds ukui-wallpapers >/dev/null
python3 -m pip download --no-deps -q -d wheel scikit-image==0.26.0
{
  echo "# Sources of these backgrounds"
  echo
  echo "Written by scripts/fetch-backgrounds.sh on $(date -u +%Y-%m-%d). Licences as each package states them."
} > SOURCES.md
list=images.txt
: > "$list"
for deb in mate-backgrounds_*.deb ukui-wallpapers_*.deb; do
  pkg=$(dpkg-deb -f "$deb" Package); ver=$(dpkg-deb -f "$deb" Version)
  dpkg-deb -x "$deb" "x-$pkg"
  { echo; echo "## Debian package $pkg $ver"; echo; echo '```'; sed -n '1,200p' "x-$pkg/usr/share/doc/$pkg/copyright"; echo '```'; } >> SOURCES.md
  case $pkg in
    mate-backgrounds) find "x-$pkg/usr/share/backgrounds/mate/nature" -type f \( -name '*.jpg' -o -name '*.png' \) | sed "s|^|$pkg |" >> "$list" ;;
    ukui-wallpapers) find "x-$pkg/usr/share/backgrounds" -maxdepth 1 -type f \( -name '*.jpg' -o -name '*.png' \) | sed "s|^|$pkg |" >> "$list" ;;
  esac
done
python3 -m zipfile -e wheel/scikit_image-0.26.0-*.whl x-skimage >/dev/null
{ echo; echo "## PyPI scikit-image 0.26.0, skimage/data (licences per image in its README)"; echo; echo '```'; cat x-skimage/skimage/data/README.txt; echo '```'; } >> SOURCES.md
for n in astronaut brick chelsea coffee grass gravel horse motorcycle_left motorcycle_right rocket camera coins page; do
  f=$(ls x-skimage/skimage/data/$n.* | head -1)
  echo "scikit-image $f" >> "$list"
done
/usr/bin/python3 - "$list" "$out" <<'PY'
import os, sys
from PIL import Image
listing, out = sys.argv[1], sys.argv[2]
n = 0
for line in open(listing):
    pkg, path = line.rstrip("\n").split(" ", 1)
    im = Image.open(path).convert("RGB")
    s = 1280 / max(im.size)
    if s < 1:
        im = im.resize((round(im.width * s), round(im.height * s)), Image.LANCZOS)
    name = "%s-%s.jpg" % (pkg, os.path.splitext(os.path.basename(path))[0])
    tmp = os.path.join(out, "." + name)
    im.save(tmp, quality=92)
    os.replace(tmp, os.path.join(out, name))
    n += 1
print("fetch-backgrounds: %d images -> %s" % (n, out))
PY
mv SOURCES.md "$out/SOURCES.md"
