# Sourced by the device scripts (gpu_check.sh, physics_check.sh, train_arm.sh) from the repository
# root: checks that .devsite's wheels fit this Python, installs them under /tmp/site and exports what
# the project needs on the lent machine (its copy of the tree has no .git: the commit comes from
# .devsite/commit).
have=$(python3 -c 'import sys; print(f"cp{sys.version_info[0]}{sys.version_info[1]}")')
[ "$have" = "$(cat .devsite/python)" ] \
    || { echo "the wheels in .devsite are for $(cat .devsite/python), this python is $have: rerun prepare.sh with PYVER"; exit 1; }
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site \
    .devsite/wheels/*.whl || exit 1
export PYTHONPATH="/tmp/site:$PWD/.devsite/site:$PWD" PYTHONUNBUFFERED=1 MUJOCO_GL=egl WANDB_MODE=offline
export DEXGRASP_COMMIT="$(cat .devsite/commit)"
