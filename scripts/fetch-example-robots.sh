#!/usr/bin/env bash
# URDFs and meshes of other arms (issue 38): the PyPI package example-robot-data 6.0.0 (its
# wheel is a cmeel prefix holding ROS description packages), unpacked under OUT (default
# runs/robots, git-ignored) for the robots named below, with SOURCES.md recording the package,
# its version, and the licence texts it carries. Nothing here goes into the tree or into CI.
# Use the URDFs with --package example-robot-data=OUT/example-robot-data, e.g.
#   robokeygen robot init runs/robots/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf \
#     --package example-robot-data=runs/robots/example-robot-data --out runs/robot-init/ur5
#
#   scripts/fetch-example-robots.sh [OUT]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
out=${1:-$root/runs/robots}
version=6.0.0
robots="ur_description xarm_description so_arm_description kinova_description"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python3 -m pip download --no-deps -q -d "$work" "example-robot-data==$version"
wheel=$(ls "$work"/example_robot_data-"$version"-*.whl)
mkdir -p "$out"
python3 - "$wheel" "$out" "$version" $robots <<'PY'
import hashlib, os, sys, zipfile
wheel, out, version, robots = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
prefix = "cmeel.prefix/share/example-robot-data/"
z = zipfile.ZipFile(wheel)
dest = os.path.join(out, "example-robot-data")
licences = []
for name in z.namelist():
    if name.endswith("/"):
        continue
    if "dist-info/licenses/" in name:
        licences.append((name, z.read(name).decode("utf-8", "replace")))
        continue
    if not name.startswith(prefix):
        continue
    rel = name[len(prefix):]
    parts = rel.split("/")
    if len(parts) < 3 or parts[0] != "robots" or parts[1] not in robots:
        continue
    if os.path.basename(rel) in ("LICENSE", "LICENSE.txt", "README.md"):
        licences.append((name, z.read(name).decode("utf-8", "replace")))
    path = os.path.join(dest, rel)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".part"
    with open(tmp, "wb") as f:
        f.write(z.read(name))
    os.replace(tmp, path)
sha = hashlib.sha256(open(wheel, "rb").read()).hexdigest()
with open(os.path.join(out, "SOURCES.md"), "w") as f:
    f.write("# Sources of these robots\n\nWritten by scripts/fetch-example-robots.sh.\n\n")
    f.write(f"- PyPI package example-robot-data {version}, wheel {os.path.basename(wheel)} (sha256 {sha})\n")
    f.write(f"- robots unpacked: {', '.join(robots)}\n\nLicence and notice texts as the wheel carries them:\n")
    for name, text in licences:
        f.write(f"\n## {name}\n\n```\n{text.strip()}\n```\n")
print(f"fetch-example-robots: {', '.join(robots)} -> {dest}")
PY
