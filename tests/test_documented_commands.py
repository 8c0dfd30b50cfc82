"""Every recipe command written in the README and docs/ is one its recipe accepts: its keys, its values,
its config's checks (what the recipe does before any work). Commands with placeholders (``<run>``,
``...``, ``[optional]``) are skipped; so are settings that name files a run makes (``outputs/...``)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from torchrl_dexgrasp.stages import configs
from torchrl_dexgrasp.utils.config import check_overrides

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: recipe -> (its schema, its config groups, its config folder), as in each recipes/<name>.py
RECIPES = {
    "ppo": (configs.PPORecipeConfig, {"optim": configs.OPTIM_PRESETS}, "ppo"),
    "curriculum": (configs.CurriculumRecipeConfig, {"optim": configs.OPTIM_PRESETS}, "curriculum"),
    "igsl": (configs.IGSLRecipeConfig, None, "igsl"),
    "vision": (configs.VisionRecipeConfig, None, "vision"),
    "sac": (configs.SACRecipeConfig, None, "sac"),
    "evaluate": (configs.EvaluateRecipeConfig, None, "evaluate"),
    "train_autoencoder": (configs.AutoencoderRecipeConfig, None, "autoencoder"),
}
_COMMAND = re.compile(r"python recipes/(" + "|".join(RECIPES) + r")\.py( .*)?$")


def _snippets(text: str) -> list[tuple[int, str]]:
    """``(line, code)``: each code-block line (joined over trailing backslashes, comment dropped) and each
    inline code span (joined over its line breaks)."""
    out, line = [], 1
    for i, part in enumerate(text.split("```")):
        if i % 2:  # a code block
            at = line
            for code in re.sub(r"\\\n", " \x00", part).split("\n"):
                out.append((at, code.split(" # ")[0].replace("\x00", "")))
                at += 1 + code.count("\x00")
        else:
            for m in re.finditer(r"`([^`]+)`", part):
                out.append((line + part.count("\n", 0, m.start()), re.sub(r"\s*\n\s*", " ", m.group(1))))
        line += part.count("\n")
    return out


def documented_commands() -> list[tuple[str, str, list[str]]]:
    """``(where, recipe, args)`` for every recipe command in the README and docs/."""
    found = []
    for path in DOCS:
        for line, code in _snippets(path.read_text()):
            m = _COMMAND.search(code.strip())
            if m is None:
                continue
            args = (m.group(2) or "").strip()
            if re.search(r"<|\.\.\.|\$|\[[a-z]", args) or "|" in args:
                continue  # a placeholder or an optional part, not a command as typed (lists of values are fine)
            found.append((f"{path.relative_to(ROOT)}:{line}", m.group(1), shlex.split(args)))
    return found


COMMANDS = documented_commands()


def test_the_docs_hold_recipe_commands():
    recipes = {recipe for _, recipe, _ in COMMANDS}
    assert len(COMMANDS) >= 30 and {"ppo", "curriculum", "igsl", "vision", "evaluate"} <= recipes, COMMANDS


@pytest.mark.parametrize("where, recipe, args", COMMANDS, ids=[w for w, _, _ in COMMANDS])
def test_a_documented_command_is_accepted_by_its_recipe(where, recipe, args):
    schema, groups, folder = RECIPES[recipe]
    settings = [a for a in args if "=" in a and not a.startswith("-")]
    # a file that a run makes (outputs/...) is not there on a fresh clone: the recipe checks it when it starts
    settings = [a for a in settings if not a.split("=", 1)[1].startswith("outputs/")]
    configs.register()
    try:
        check_overrides(schema, settings, recipe, groups=groups)
        with initialize_config_dir(str(ROOT / "recipes" / "config" / folder), version_base=None):
            raw = compose(config_name=folder, overrides=settings)
        configs.to_object(raw, recipe, overrides=settings)
    except SystemExit as err:
        pytest.fail(f"{where}: python recipes/{recipe}.py {' '.join(args)}\n  refused: {err}")
