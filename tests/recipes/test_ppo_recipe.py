"""recipes/ppo.py and recipes/evaluate.py: every config field from the command line, one-line errors,
and a trained policy that the evaluation recipe reproduces from its saved spec."""

import dataclasses
import json
import os
import subprocess
import sys
import typing
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_dexgrasp.modules.specs import load_policy
from torchrl_dexgrasp.stages import configs
from torchrl_dexgrasp.stages.evaluate import policy_scene
from torchrl_dexgrasp.utils.config import check_overrides, schema_paths

ROOT = Path(__file__).resolve().parents[2]
# 16-step episodes: two per env in the 32 steps of 256 frames (the last batch ends the second), and short evaluations
TINY = ["env.num_envs=8", "collector.total_frames=256", "model.hidden=[32,32]", "logger.backend=csv",
        "env.episode_length=16"]  # fmt: skip


def _recipe(name, *args, timeout=300, extra_env=None):
    env = {**os.environ, "WANDB_MODE": "offline", **(extra_env or {})}
    return subprocess.run([sys.executable, str(ROOT / "recipes" / f"{name}.py"), *args], env=env,
                          capture_output=True, text=True, timeout=timeout)  # fmt: skip


def test_ppo_recipe_trains_and_evaluate_reproduces_its_numbers(tmp_path):
    run = tmp_path / "run"
    proc = _recipe("ppo", f"hydra.run.dir={run}", *TINY, "eval.episodes_per_task=3", "env.scene.root_force=300",
                   "env.reward=reference_lifted")  # the preset that computes the object's lowest point each step
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((run / "result.json").read_text())
    assert result["final"]["frames"] == 256 and result["preset"] == "cpu" and result["scene"]["root_force"] == 300
    assert result["final"]["train/episode_length"] == 16 and result["config"]["env"]["episode_length"] == 16
    assert result["config"]["env"]["reward"] == "reference_lifted" and "train/r_lift" in result["final"]
    assert result["eval"]["train"]["episodes"] == 3
    assert torch.load(run / "checkpoint.pt", weights_only=True)["policy"]["modules"]["actor"][
        "module.0.module.0.count"] == 256  # the observation statistics travel with the weights
    assert policy_scene(run / "policy.pt").root_force == 300  # the shipped file alone knows its physics
    # the evaluation recipe rebuilds the policy from its spec and gets the recipe's numbers again
    proc = _recipe("evaluate", f"hydra.run.dir={tmp_path / 'eval'}", f"policy={run / 'policy.pt'}", "seed=1",
                   "episodes_per_task=3", "video=false")  # the PPO recipe evaluates with seed + 1
    assert proc.returncode == 0, proc.stderr[-3000:]
    again = json.loads((tmp_path / "eval" / "result.json").read_text())
    assert again["scene"]["root_force"] == 300 and again["episode_length"] == 16  # the policy's own episodes
    for key in ("success", "success_held", "episodes"):
        assert again["summary"]["train"][key] == result["eval"]["train"][key], key


def _other_value(path: str, default, kind):
    """A valid value for ``path`` other than its default."""
    choices = {"env.objects": "procedural", "loss.minibatches": 8, "curriculum.kind": "ocl",
               "curriculum.levels": [1, 8, 32],
               "curriculum.stage_frames": [1000, 2000, 3000], "env.reward": "paper", "optim.kl": "approx",
               "optim.precision": "bf16", "optim.adam": "fused", "optim.linear": "onednn",
               "logger.backend": "csv", "device": "cuda:1", "env.benchmark_preset": "tiny",
               "env.split": "unseen_object",
               "model.obs_key": "obs", "env.category": "sphere", "tasks.objects": "procedural", "policy": "a/run",
               "env.scene.hand_start": [0.0, 0.0, 0.25], "env.scene.target": [0.0, 0.0, 0.35],
               "scene.hand_start": [0.0, 0.0, 0.25], "scene.target": [0.0, 0.0, 0.35],
               "tasks.splits": ["train"], "env.latent": "runs/ae/encoder.pt", "benchmark.objects": "procedural",
               "data.rotation": "so3", "model.normalize": "fixed", "benchmark.preset": "tiny", "start": "a/run",
               "igsl.mode": "stacked", "igsl.criterion": "generalist", "igsl.distiller": "bc", "gail.hidden": [7, 5],
               "igsl.clustering": "random",
               "cloud.geoms": "visual", "cloud.sampling": "random", "cloud.pad": "repeat", "model.backbone": "transpn",
               "model.transpn.embed": 8, "model.transpn.heads": 2, "model.pn.out_dim": 32, "loop": True,
               "teachers": "a/run", "igsl.teachers_from": "a/run",
               "distill.act": "teacher", "distill.precision": "bf16", "distill.adam": "fused",
               "distill.linear": "onednn",
               "collector.backend": "ray", "optim.kl_timing": "before_step", "dapg.demo_actions": "sample",
               "gail.demo_actions": "sample"}  # fmt: skip
    if path in choices:
        return choices[path]
    if path == "distill.student_std":  # the igsl recipe's default is "own", the vision recipe's "teachers"
        return "teachers" if default == "own" else "own"
    if path.split(".")[-1] in ("substeps", "max_parts"):
        return 3
    if isinstance(default, bool):
        return not default
    if isinstance(default, int):
        return default + 1
    if isinstance(default, float):
        return round(default * 0.5, 6) if default else 0.1
    if isinstance(default, (tuple, list)):
        return [7, 5]
    if default is None:  # optional overrides and counts
        return 3 if kind in (int, int | None) else 0.07
    return default + "x"


def _leaves(schema):
    paths = schema_paths(schema)
    return [p for p in paths if not any(q.startswith(p + ".") for q in paths)]


def _default(schema, path):
    obj = schema()
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _kind(schema, path):
    *parents, leaf = path.split(".")
    cls = schema
    for part in parents:
        cls = typing.get_type_hints(cls)[part]
    return typing.get_type_hints(cls)[leaf]


def _context(path: str, folder, recipe: str) -> list[str]:
    """The ``objects`` a setting is read with (one that no other objects read is refused)."""
    if recipe == "igsl" and path != "start":  # it needs a generalist to start from
        return ["start=a/run", *_context(path, folder, "curriculum")]  # its preset: the curriculum's objects
    if recipe == "vision" and path == "start":  # a saved VG_1 starts the loop
        return ["loop=true"]
    if recipe == "vision":  # its preset trains on the compare benchmark too
        return [] if path.startswith("collector.") else _context(path, folder, "curriculum")
    if recipe == "curriculum" and path == "collector.workers":  # workers are refused with a curriculum
        return ["curriculum.kind=none"]
    group, _, leaf = path.partition(".")
    if group not in ("env", "tasks", "benchmark"):
        return []
    leaf = leaf.split(".")[0]
    if recipe == "curriculum" and leaf in ("category", "scale"):  # its preset trains on the compare benchmark
        return ["env.objects=builtin"]
    if leaf in ("mesh_scales", "meshes"):
        return [f"{group}.objects={folder}"]
    if group != "benchmark" and leaf in ("benchmark_preset", "benchmark_seed", "split", "num_tasks",
                                         "num_categories", "splits", "max_tasks"):  # fmt: skip
        return [f"{group}.objects=procedural"]
    return []


@pytest.mark.parametrize("recipe, schema, prog", [("ppo", configs.PPORecipeConfig, "ppo"),
                                                   ("evaluate", configs.EvaluateRecipeConfig, "evaluate"),
                                                   ("sac", configs.SACRecipeConfig, "sac"),
                                                   ("autoencoder", configs.AutoencoderRecipeConfig, "ae"),
                                                   ("curriculum", configs.CurriculumRecipeConfig, "curriculum"),
                                                   ("igsl", configs.IGSLRecipeConfig, "igsl"),
                                                   ("vision", configs.VisionRecipeConfig, "vision")])
def test_every_config_field_is_reachable_from_the_command_line(recipe, schema, prog, tmp_path):
    """Every leaf of the schema set to another value on the command line arrives in the config. Fields
    that are read with the same objects context are set together in one composition (a hydra compose
    costs ~0.5 s, and a recipe has ~120 fields); a group the config refuses as a whole is split in
    halves until each part is accepted, down to single fields, each of which must be."""
    configs.register()
    leaves = _leaves(schema)
    assert len(leaves) > 15
    groups: dict[tuple, list] = {}
    with initialize_config_dir(str(ROOT / "recipes" / "config" / recipe), version_base=None):
        for path in leaves:
            value = _other_value(path, _default(schema, path), _kind(schema, path))
            if isinstance(value, dict):  # hydra's grammar: unquoted keys
                text = "{" + ",".join(f"{k}:{json.dumps(v)}" for k, v in value.items()) + "}"
            else:
                text = json.dumps(value) if not isinstance(value, str) else value
            context = _context(path, tmp_path, recipe)
            if recipe == "vision" and path == "collector.workers":  # reachable, and refused in one line
                overrides = [f"{path}={text}", *context]
                with pytest.raises(SystemExit, match="vision distillation collects in one process"):
                    configs.to_object(compose(config_name=recipe, overrides=overrides), prog, overrides=overrides)
                continue
            groups.setdefault(tuple(context), []).append((path, text, value))

        def reached(fields, context):
            overrides = [*(f"{path}={text}" for path, text, _ in fields), *context]
            cfg = configs.to_object(compose(config_name=recipe, overrides=overrides), prog, overrides=overrides)
            for path, _, value in fields:
                got = cfg
                for part in path.split("."):
                    got = getattr(got, part)
                assert (list(got) if isinstance(got, tuple) else got) == value, path

        def bisect(fields, context):  # settings refused together (e.g. backend=ray with sync=false): halves
            try:
                reached(fields, context)
            except (SystemExit, ValueError, TypeError, KeyError, AssertionError):  # one field alone must pass
                if len(fields) == 1:
                    raise
                bisect(fields[: len(fields) // 2], context)
                bisect(fields[len(fields) // 2:], context)

        for context, fields in groups.items():
            bisect(fields, list(context))


def test_presets_share_one_group_name():
    configs.register()
    with initialize_config_dir(str(ROOT / "recipes" / "config" / "ppo"), version_base=None):
        paper = configs.to_object(compose(config_name="ppo", overrides=["preset=paper"]), "ppo")
    assert paper.preset_name == "paper" and paper.env.num_envs == 1024 and paper.model.hidden == (1024, 1024, 512, 512)
    assert paper.env.scene.root_force is None  # the reference root
    assert (ROOT / "recipes" / "config" / "autoencoder" / "preset" / "paper.yaml").is_file()


@pytest.mark.parametrize("recipe", ["ppo", "curriculum"])
def test_optim_fast_sets_the_fastest_update_and_a_field_on_the_command_line_still_wins(recipe):
    from torchrl_dexgrasp.configs.algorithms import FAST_OPTIM, PPOOptimConfig

    configs.register()
    with initialize_config_dir(str(ROOT / "recipes" / "config" / recipe), version_base=None):
        def optim(*overrides):
            return configs.to_object(compose(config_name=recipe, overrides=list(overrides)), recipe).optim

        default, fast, mixed = optim(), optim("optim=fast"), optim("optim=fast", "optim.adam=default", "optim.lr=1e-4")
    assert default == PPOOptimConfig()  # optim=default: the dataclass's own
    assert fast == PPOOptimConfig(**FAST_OPTIM) and FAST_OPTIM["compile"] and FAST_OPTIM["fused_loss"]
    assert mixed == PPOOptimConfig(**{**FAST_OPTIM, "adam": "default", "lr": 1e-4})


@pytest.mark.parametrize("arg, message", [
    ("kl=approx", "ppo: unknown setting 'kl'; did you mean 'optim.kl'?"),  # refused before hydra starts
    ("loss.epochs=0", "ppo: loss.epochs must be an integer >= 1, got 0"),  # by the config, inside the hydra main
    ("env.scene.root_force=-1", "ppo: SceneConfig.root_force must be > 0, got -1"),  # when the scene is built
])  # fmt: skip
def test_a_bad_override_fails_in_one_line_naming_the_field(tmp_path, arg, message):
    """The command line as a user meets it, one refusal from each place a recipe refuses (one that
    gets as far as its env costs ~10 s of imports here: the other config refusals are checked in-process below)."""
    proc = _recipe("ppo", f"hydra.run.dir={tmp_path}", *TINY, arg)
    assert proc.returncode != 0 and message in proc.stderr, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "checkpoint.pt").exists()


_NO_TORCH = """
import runpy, sys
sys.argv = [sys.argv[1], *sys.argv[2:]]
try:
    runpy.run_path(sys.argv[0], run_name="__main__")
except SystemExit as err:
    print(err)
heavy = [m for m in ("torch", "torchrl", "mujoco", "trimesh", "coacd") if m in sys.modules]
print(f"imported {heavy}" if heavy else "nothing heavy imported")
"""


@pytest.mark.parametrize("recipe, arg, message", [
    ("ppo", "kl=approx", "ppo: unknown setting 'kl'; did you mean 'optim.kl'?"),
    ("ppo", "loss.epochs=0", "ppo: loss.epochs must be an integer >= 1, got 0"),
    ("curriculum", "curriculum.kind=foo", "curriculum: curriculum.kind must be 'geo', 'ocl' or 'none', got 'foo'"),
    ("igsl", "igsl.distiler=bc", "igsl: unknown setting 'igsl.distiler'; did you mean 'igsl.distiller'"),
    ("vision", "cloud.num_point=64", "vision: unknown setting 'cloud.num_point'; did you mean 'cloud.num_points'"),
    ("sac", "sac.tau=2", "sac: gamma must lie in [0, 1], tau in (0, 1], lr and alpha_init > 0"),
    ("evaluate", "polcy=x", "evaluate: unknown setting 'polcy'; did you mean 'policy'?"),
    ("train_autoencoder", "optim.step=3", "train_autoencoder: unknown setting 'optim.step'"),
    ("curriculum", "optim=fastest", "curriculum: optim=fastest: no such optim preset; the options are default, fast"),
])  # fmt: skip
def test_every_recipe_refuses_a_bad_setting_before_it_imports_torch(tmp_path, recipe, arg, message):
    """The settings are dataclasses that import neither torch nor the simulator nor the mesh tools
    (torchrl_dexgrasp.configs): a typo or a bad value is refused in about a second, not after the ~10 s of
    torch, torchrl, MuJoCo and trimesh imports."""
    proc = subprocess.run([sys.executable, "-c", _NO_TORCH, str(ROOT / "recipes" / f"{recipe}.py"),
                           f"hydra.run.dir={tmp_path}", arg], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "WANDB_MODE": "offline"})  # fmt: skip
    assert message in proc.stdout and proc.stdout.strip().endswith("nothing heavy imported"), proc.stdout + proc.stderr


@pytest.mark.parametrize("schema, prog, args, message", [
    (configs.PPORecipeConfig, "ppo", ["+optim.lrr=0.1"], "ppo: unknown setting 'optim.lrr'; did you mean 'optim.lr'"),
    (configs.PPORecipeConfig, "ppo", ["env.scene.root_forc=300"],
     "ppo: unknown setting 'env.scene.root_forc'; did you mean 'env.scene.root_force'"),
    (configs.PPORecipeConfig, "ppo", ["env.num_envs=2.5"],
     "ppo: env.num_envs=2.5: Value '2.5' of type 'float' could not be converted to Integer"),
    (configs.PPORecipeConfig, "ppo", ["env.objects=no/such/folder"],
     "ppo: env.objects='no/such/folder' is not 'builtin', 'procedural', or an existing folder (of mesh files, or a "
     "UniDexGrasp root)"),
    (configs.PPORecipeConfig, "ppo", ["env.num_envs=10", "loss.minibatches=3"],
     "ppo: a batch of 80 frames does not split into loss.minibatches=3 equal minibatches; use a divisor of 80"),
    (configs.PPORecipeConfig, "ppo", ["env.num_envs=7", "collector.rollout_steps=1", "loss.minibatches=4"],
     "ppo: a batch of 7 frames does not split into loss.minibatches=4 equal minibatches"),
    (configs.PPORecipeConfig, "ppo", ["collector.total_frames=1000"],
     "ppo: collector.total_frames=1000 is less than one batch (env.num_envs=256 x collector.rollout_steps=8 = 2048 "
     "frames)"),
    (configs.PPORecipeConfig, "ppo", ["env.num_envs=64", "collector.total_frames=1000", "collector.workers=2"],
     "ppo: collector.total_frames=1000 is less than one batch (collector.workers=2 x env.num_envs=64 x "
     "collector.rollout_steps=8 = 1024 frames)"),
    (configs.PPORecipeConfig, "ppo", ["collector.backend=mpi"],
     "ppo: collector.backend must be one of process, ray, got 'mpi'"),
    (configs.CurriculumRecipeConfig, "curriculum", ["collector.workers=2"],
     "curriculum: collector.workers=2: a curriculum changes what the env samples"),
    (configs.SACRecipeConfig, "sac", ["env.num_envs=8", "collector.total_frames=4"],
     "sac: collector.total_frames=4 is less than one batch"),
    (configs.PPORecipeConfig, "ppo", ["eval.episodes_per_task=-1"],
     "ppo: eval.episodes_per_task and eval.every must be >= 0"),
    (configs.PPORecipeConfig, "ppo", ["env.benchmark_preset=compare"],
     "ppo: env.benchmark_preset='compare' is not read with env.objects=builtin (it reads category, scale); drop it"),
    (configs.PPORecipeConfig, "ppo", ["env.num_tasks=64"],
     "ppo: env.num_tasks=64 is not read with env.objects=builtin"),
    (configs.PPORecipeConfig, "ppo", ["env.objects=procedural", "env.category=mug"],
     "ppo: env.category='mug' is not read with env.objects=procedural (it reads benchmark_preset, benchmark_seed, "
     "num_categories, num_tasks, split); drop it"),
    (configs.PPORecipeConfig, "ppo", ["env.objects=procedural", "env.split=test"],
     "ppo: env.split must be one of train, unseen_object, unseen_category, got 'test'"),
    (configs.EvaluateRecipeConfig, "evaluate", ["tasks.objects=procedural", "tasks.mesh_scales=[0.05]"],
     "evaluate: tasks.mesh_scales=[0.05] is not read with tasks.objects=procedural"),
    (configs.EvaluateRecipeConfig, "evaluate", ["tasks.objects=procedural", "tasks.splits=[train,val]"],
     "evaluate: tasks.splits must be a non-empty list of train, unseen_object, unseen_category"),
    (configs.AutoencoderRecipeConfig, "ae", ["benchmark.objects=builtin"],
     "ae: benchmark.objects=builtin is one object: the autoencoder needs a task set"),
    (configs.VisionRecipeConfig, "vision", ["model.backbone=transpn", "model.transpn.head_widths=[8]"],
     "vision: unknown setting 'model.transpn.head_widths'"),
    (configs.VisionRecipeConfig, "vision", ["model.backbone=transpn", "model.transpn.embed=30"],
     "vision: model.transpn: embed, heads, blocks and out_dim must be >= 1 and embed a multiple of heads, got "
     "embed=30, heads=4"),
])  # fmt: skip
def test_a_bad_setting_is_refused_before_any_work_in_one_line(schema, prog, args, message):
    """What a recipe does before any work: check the keys, then build the config (its checks)."""
    recipe = {"ppo": "ppo", "sac": "sac", "evaluate": "evaluate", "ae": "autoencoder", "curriculum": "curriculum",
              "vision": "vision"}[prog]  # fmt: skip
    message_got = _refusal(recipe, schema, prog, args)
    assert message_got.startswith(message) and "\n" not in message_got, message_got


def test_each_backbone_gets_its_own_preset_widths():
    """model.backbone=transpn on the CPU preset builds the preset's narrow transpn (the preset's pn widths
    would not fit it); each backbone's settings are its constructor's arguments and defaults."""
    import inspect

    from torchrl_dexgrasp.configs.models import BACKBONE_CONFIGS
    from torchrl_dexgrasp.modules.vision import BACKBONES, make_vision_actor

    for name, cls in BACKBONES.items():
        params = {k: p.default for k, p in inspect.signature(cls).parameters.items() if k != "state_dim"}
        assert params == dataclasses.asdict(BACKBONE_CONFIGS[name]()), name
    configs.register()
    for backbone, expected in (("pn", {"point_widths": (64, 128), "head_widths": (128,), "out_dim": 64}),
                               ("transpn", {"embed": 64, "heads": 4, "blocks": 2, "dropout": 0.1,
                                            "point_widths": (64, 64), "out_dim": 64})):  # fmt: skip
        with initialize_config_dir(str(ROOT / "recipes" / "config" / "vision"), version_base=None):
            raw = compose(config_name="vision", overrides=[f"model.backbone={backbone}"])
        cfg = configs.to_object(raw, "vision", overrides=[f"model.backbone={backbone}"])
        assert cfg.model.chosen_kwargs() == expected
        net = make_vision_actor(backbone, 197, 24, hidden=(8,), backbone_kwargs=cfg.model.chosen_kwargs())
        assert net.module[0].module.backbone.out_dim == 64
    with initialize_config_dir(str(ROOT / "recipes" / "config" / "vision"), version_base=None):
        raw = compose(config_name="vision", overrides=["preset=paper", "model.backbone=transpn"])
    paper = configs.to_object(raw, "vision", overrides=["preset=paper", "model.backbone=transpn"])
    assert paper.preset_name == "paper"
    assert paper.model.chosen_kwargs() == dataclasses.asdict(BACKBONE_CONFIGS["transpn"]())  # the paper's widths
    assert paper.cloud.num_points == 1024 and paper.distill.buffer_steps == 2000 and paper.distill.replay_ratio is None


def _refusal(recipe, schema, prog, args, then=None) -> str:
    """The one-line SystemExit of ``recipes/<recipe>.py <args>``, in-process: the recipe's key check, its
    config, then ``then(cfg, raw)`` (the recipe's first step, where its refusal needs the inputs read)."""
    configs.register()
    with pytest.raises(SystemExit) as err:
        check_overrides(schema, args, prog)
        with initialize_config_dir(str(ROOT / "recipes" / "config" / recipe), version_base=None):
            raw = compose(config_name=recipe, overrides=args)
        cfg = configs.to_object(raw, prog, overrides=args)
        if then is not None:
            then(cfg, raw)
    return str(err.value)


def test_a_presets_object_settings_are_not_refused_with_other_objects(tmp_path):
    """The curriculum preset sets env.benchmark_preset for its procedural default; a user who names a
    mesh folder must not be told to drop a setting they never gave."""
    configs.register()
    args = [f"env.objects={tmp_path}", "curriculum.kind=none"]
    with initialize_config_dir(str(ROOT / "recipes" / "config" / "curriculum"), version_base=None):
        cfg = configs.to_object(compose(config_name="curriculum", overrides=args), "curriculum", overrides=args)
        assert cfg.env.objects == str(tmp_path) and cfg.env.benchmark_preset == "compare"  # the preset's, unread
        with pytest.raises(SystemExit, match="env.benchmark_preset='tiny' is not read with env.objects="):
            more = [*args, "env.benchmark_preset=tiny"]
            configs.to_object(compose(config_name="curriculum", overrides=more), "curriculum", overrides=more)


def _mesh_folder(root):
    import trimesh

    (root / "box").mkdir(parents=True)
    trimesh.creation.box((0.1, 0.08, 0.05)).export(root / "box" / "brick.stl")
    (root / "can").mkdir()
    trimesh.creation.cylinder(0.04, 0.12).export(root / "can" / "tin.obj")
    (root / "can" / "broken.stl").write_text("not a mesh")
    return root


def test_recipes_train_and_evaluate_on_a_mesh_folder(tmp_path):
    """env.objects=<folder> and tasks.objects=<folder> run on those meshes, and say so in the result."""
    folder = _mesh_folder(tmp_path / "meshes")
    env = {"TORCHRL_DEXGRASP_CACHE": str(tmp_path / "cache")}
    run = tmp_path / "run"
    proc = _recipe("ppo", f"hydra.run.dir={run}", *TINY, "eval.episodes_per_task=1", f"env.objects={folder}",
                   "env.mesh_scales=[0.08]", "env.num_tasks=null", extra_env=env)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((run / "result.json").read_text())
    assert result["tasks"] == {"train": ["box/brick@0.08", "can/tin@0.08"]}
    assert result["objects"]["source"] == "folder" and result["objects"]["skipped"] == [
        ["can/broken.stl", "unreadable: no geometry could be read (is it really a .stl file?)"]]
    assert sorted(t["name"] for t in result["eval"]["per_task"]) == result["tasks"]["train"]
    proc = _recipe("evaluate", f"hydra.run.dir={tmp_path / 'eval'}", f"policy={run}", "episodes_per_task=1",
                   "video=false", f"tasks.objects={folder}", "tasks.mesh_scales=[0.06]", extra_env=env)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    again = json.loads((tmp_path / "eval" / "result.json").read_text())
    assert again["tasks"] == ["box/brick@0.06", "can/tin@0.06"] and again["objects"]["source"] == "folder"
    assert "has no unseen_object, unseen_category split" in proc.stdout


def test_curriculum_recipe_walks_its_stages_and_records_them(tmp_path):
    run = tmp_path / "run"
    proc = _recipe("curriculum", f"hydra.run.dir={run}", "env.num_envs=8", "model.hidden=[32]", "logger.backend=csv",
                   "env.benchmark_preset=tiny", "env.num_tasks=6", "collector.total_frames=384",
                   "curriculum.levels=[1,3]", "curriculum.stage_frames=[64,128]", "curriculum.bank_samples=24",
                   "eval.episodes_per_task=1", "eval.max_tasks=2", "env.episode_length=16",
                   extra_env={"TORCHRL_DEXGRASP_CACHE": str(tmp_path / "cache")})  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((run / "result.json").read_text())
    cur = result["hooks"][0]
    assert [s["name"] for s in cur["stages"]] == ["geo0:1", "geo1:3", "all"] and cur["stages"][2]["tasks"] == "all"
    assert [(h["stage"], h["frames"]) for h in cur["history"]] == [("geo0:1", 64), ("geo1:3", 192)]
    assert result["final"]["curriculum/stage"] == 2 and result["final"]["frames"] == 384
    assert len(result["tasks"]["train"]) == 6


_TINY_TASKS = ["env.objects=procedural", "env.benchmark_preset=tiny", "env.num_tasks=6", "env.episode_length=16"]


@pytest.fixture(scope="module")
def latent_generalist(tmp_path_factory):
    """``(folder, cache)``: one tiny PPO generalist (``folder / "sg1"``) with the geometry latent of
    ``folder / "encoder.pt"`` in its state, trained at root force 300 on the tiny procedural benchmark:
    the iGSL recipe test's start and the vision recipe test's teacher (one recipe start-up for both)."""
    from torchrl_dexgrasp.modules.pointnet import PointNetEncoder, save_encoder

    root = tmp_path_factory.mktemp("generalist")
    torch.manual_seed(0)
    save_encoder(PointNetEncoder(), root / "encoder.pt")
    cache = {"TORCHRL_DEXGRASP_CACHE": str(root / "cache")}
    proc = _recipe("ppo", f"hydra.run.dir={root / 'sg1'}", *_TINY_TASKS, "env.num_envs=8",
                   f"env.latent={root}/encoder.pt", "collector.total_frames=128", "model.hidden=[32]",
                   "logger.backend=csv", "eval.episodes_per_task=0", "env.scene.root_force=300",
                   extra_env=cache)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return root, cache


def test_igsl_recipe_runs_the_loop_from_a_saved_generalist_and_resumes(tmp_path, monkeypatch, latent_generalist):
    root, cache = latent_generalist
    sg1 = root / "sg1"
    tasks = [*_TINY_TASKS, "env.num_envs=8", f"env.latent={root}/encoder.pt"]
    run = tmp_path / "igsl"
    loop = [f"hydra.run.dir={run}", f"start={sg1}", *tasks, "igsl.clusters=2", "igsl.mode=stacked",
            "igsl.specialist_frames=64", "igsl.distill_frames=32", "igsl.rollout_steps=2", "igsl.max_iterations=1",
            "igsl.eval_entries=2", "igsl.bank_samples=24", "distill.buffer_steps=4", "distill.epochs=1",
            "eval.episodes_per_task=1", "eval.max_tasks=1", "env.scene.root_force=300",
            "logger.backend=csv"]  # fmt: skip
    proc = _recipe("igsl", *loop, extra_env=cache)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for sub in ("specialists/stacked", "distill"):  # every run of the loop logs its curves (logger.*)
        assert (run / "iter_0" / sub / "run" / "scalars" / "train" / "reward.csv").read_text().strip()
    result = json.loads((run / "result.json").read_text())
    its = result["igsl"]["iterations"]
    assert len(its) == 1 and result["frames"] == 2 * 64 + 32
    # the loop's last generalist knows its physics and frames, as every run's policy does
    assert policy_scene(run / "policy.pt").root_force == 300 and load_policy(run).meta["frames"] == 2 * 64 + 32
    assert len(its[0]["specialists"]["own_cluster_held"]) == 2 and "unseen_category" in its[0]["generalist"]["splits"]
    names = [[e["name"] for e in load_policy(p).spec.observation] for p in (run / "policy.pt", sg1)]
    assert names[0] == names[1] and names[0][-1] == "state_observation"
    proc = _recipe("igsl", *loop, "resume=true", extra_env=cache)  # finished: every run and evaluation read back
    assert proc.returncode == 0, proc.stderr[-3000:]
    again = json.loads((run / "result.json").read_text())
    assert again["igsl"]["iterations"] == its
    assert len(result["starts"]) == 1 and len(again["starts"]) == 2 and again["starts"][1]["commit"] == again["commit"]
    from torchrl_dexgrasp.stages.train import load_teachers  # the vision recipe's teachers from this loop

    teachers = load_teachers(run, iteration=0)
    assert teachers.described == "2 specialists of iteration 0" and teachers.stacked.num == 2
    assert teachers.scene["root_force"] == 300  # the specialists' own scene, which the vision recipe checks
    from torchrl_dexgrasp.stages.igsl import export_specialists

    export_specialists(run, tmp_path / "specialists.pt")  # one file for the repository: the same teachers
    exported = load_teachers(tmp_path / "specialists.pt")
    assert exported.described == "2 specialists of iteration 0 (exported)" and exported.scene == teachers.scene
    obs = torch.randn(6, exported.spec.kwargs["obs_dim"])
    assert torch.equal(exported.route({"observation": obs}), teachers.route({"observation": obs}))
    assert torch.allclose(exported.stacked(obs)[0], teachers.stacked(obs)[0])
    assert exported.spec.observation[-1]["name"] == teachers.spec.observation[-1]["name"]
    # exported specialists evaluate as one policy, each env routed: two copies of SG_1 act as SG_1 does
    from tensordict import TensorDict

    from torchrl_dexgrasp.modules.ensemble import stacked_actor_critic
    from torchrl_dexgrasp.modules.specs import save_policy
    from torchrl_dexgrasp.stages.train import routed_specialists

    one, shipped = load_policy(sg1), load_policy(tmp_path / "specialists.pt")
    twins = stacked_actor_critic([one.actor] * 2, [one.modules["critic"]] * 2)
    save_policy(tmp_path / "twins.pt", shipped.spec, dict(zip(("actor", "critic"), twins)), shipped.meta)
    policy, make_transform, described = routed_specialists(load_policy(tmp_path / "twins.pt"), tmp_path / "twins.pt")
    with pytest.raises(ValueError, match="no exported specialists file"):  # one policy is no specialists
        routed_specialists(one, sg1)
    obs = torch.randn(64, exported.spec.kwargs["obs_dim"], generator=torch.Generator().manual_seed(0))
    assert exported.route({"observation": obs}).unique().numel() == 2  # both members act
    action = policy(TensorDict({"observation": obs}, [64]))["action"]
    assert torch.allclose(action, one.actor.module[0].module(obs)[0], atol=1e-5)
    assert described == "2 specialists of iteration 0 (exported), routed by their GeoClusters"
    assert [t.__class__ for t in make_transform()] == [t.__class__ for t in one.make_transform()]
    proc = _recipe("evaluate", f"hydra.run.dir={tmp_path / 'eval_twins'}", f"policy={tmp_path / 'twins.pt'}",
                   "episodes_per_task=1", "num_envs=1", "video=false", extra_env=cache)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    evaluated = json.loads((tmp_path / "eval_twins" / "result.json").read_text())
    assert evaluated["policy_is"] == described and evaluated["scene"]["root_force"] == 300
    for where, iteration, message in ((run, 1, "has 1 finished iteration"), (sg1, 0, "no iGSL run")):
        with pytest.raises(SystemExit, match=message):
            load_teachers(where, iteration=iteration)
    from torchrl_dexgrasp.stages.train import igsl_inputs  # the recipe's first step: its refusals, in-process

    assert "start=" in _refusal("igsl", configs.IGSLRecipeConfig, "igsl", tasks, then=lambda cfg, raw: igsl_inputs(cfg))
    monkeypatch.setenv("TORCHRL_DEXGRASP_CACHE", cache["TORCHRL_DEXGRASP_CACHE"])
    other = [a for a in loop if not a.startswith(("hydra.run.dir", "env.scene"))]  # the default root force
    last = _refusal("igsl", configs.IGSLRecipeConfig, "igsl", other, then=lambda cfg, raw: igsl_inputs(cfg))
    assert "another scene (root_force=300" in last and "env.scene" in last


def _stds(actor) -> torch.Tensor:
    """The per-dimension std of an actor with a state-independent, exp-mapped scale."""
    from torchrl_dexgrasp.modules.mlp import find_state_independent_scale

    return find_state_independent_scale(actor).state_independent_scale.detach().exp()


def test_vision_recipe_distils_a_state_teacher_and_reports_both(tmp_path, monkeypatch, latent_generalist):
    root, cache = latent_generalist
    sg1 = root / "sg1"
    tasks = [*_TINY_TASKS, "env.num_envs=4", "eval.episodes_per_task=1", "eval.max_tasks=1",
             "env.scene.root_force=300"]  # the teacher's scene
    run = tmp_path / "vision"
    proc = _recipe("vision", f"hydra.run.dir={run}", f"teachers={sg1}", *tasks, "cloud.resolution=8",
                   "cloud.num_points=32", "model.pn={point_widths:[8,16],head_widths:[16],out_dim:8}",
                   "model.hidden=[16]", "model.critic_hidden=[16]", "collector.total_frames=16",
                   "distill.buffer_steps=4", "distill.epochs=1", "logger.backend=csv", "loop=true", "igsl.clusters=2",
                   "igsl.max_iterations=1", "igsl.specialist_frames=16", "igsl.distill_frames=8",
                   "igsl.rollout_steps=2", "igsl.eval_entries=2", "igsl.bank_samples=8", extra_env=cache)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((run / "result.json").read_text())
    assert result["teachers_are"] == "one generalist" and result["final"]["frames"] == 16
    assert len(result["loop"]["iterations"]) == 1 and result["loop"]["stage"] == "VisionStage"
    from torchrl_dexgrasp.stages.train import last_ppo_lr  # the vision specialists start at the teacher's last lr

    assert result["loop"]["config"]["specialist_lr"] == last_ppo_lr(sg1) is not None
    assert (run / "loop" / "policy.pt").exists() and "final_over_teachers" in result["eval"]
    assert policy_scene(run / "loop" / "policy.pt") == policy_scene(run / "policy.pt")  # the loop's own physics
    assert set(result["eval"]["student"]) == set(result["eval"]["teachers"]) >= {"train", "unseen_category"}
    student = load_policy(run / "policy.pt")
    assert set(student.actor.in_keys) == {("pointcloud", "points"), ("pointcloud", "mask"), "robot_state"}
    assert [e["name"] for e in student.spec.observation][-2:] == ["scene_point_cloud", "robot_observation"]
    # the loop from the saved VG_1 (start=): no distillation, the same loop as from the VG_1 in memory
    again = tmp_path / "from_saved"
    loop_args = [a for a in proc.args[2:] if not a.startswith(("hydra.run.dir", "collector.total_frames"))]
    proc = _recipe("vision", f"hydra.run.dir={again}", f"start={run / 'policy.pt'}", *loop_args, extra_env=cache)
    assert proc.returncode == 0, proc.stderr[-3000:]
    second = json.loads((again / "result.json").read_text())
    assert second["start"] == str(run / "policy.pt") and second["start_meta"]["frames"] == 16
    assert second["evals"] == [] and not (again / "checkpoint.pt").exists()  # VG_1 was not distilled again
    from torchrl_dexgrasp.algorithms.ppo import policy_std  # its distillation gave it its teacher's std

    teacher_std = policy_std(load_policy(sg1).actor)
    teacher_stds, student_stds = _stds(load_policy(sg1).actor), _stds(student.actor)
    # per action dimension, as distillation copies it (the mean over dimensions can stay within 1e-6 of the
    # init's after a few Adam steps of +-lr each): the teacher's, not the init std
    assert torch.allclose(student_stds, teacher_stds, rtol=1e-5) and (teacher_stds - 0.5).abs().max() > 1e-4
    assert policy_std(student.actor) == pytest.approx(teacher_std)
    assert second["start_meta"]["std"] == pytest.approx({"saved": teacher_std, "teachers": teacher_std})
    assert second["eval"]["student"] == result["eval"]["student"]  # the same VG_1, evaluated the same
    first_loop, second_loop = load_policy(run / "loop" / "policy.pt"), load_policy(again / "loop" / "policy.pt")
    for name, module in first_loop.modules.items():
        for (key, a), b in zip(module.state_dict().items(), second_loop.modules[name].state_dict().values()):
            assert torch.equal(a, b), (name, key)
    # resumed when finished: VG_1 and the teachers are not evaluated again (their result is kept with
    # their fingerprints), and the record is the same
    kept = (again / "eval_vg1.json").stat().st_mtime_ns
    proc = _recipe("vision", f"hydra.run.dir={again}", f"start={run / 'policy.pt'}", *loop_args, "resume=true",
                   extra_env=cache)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (again / "eval_vg1.json").stat().st_mtime_ns == kept
    resumed = json.loads((again / "result.json").read_text())
    assert resumed["eval"] == second["eval"] and resumed["loop"]["iterations"] == second["loop"]["iterations"]
    from torchrl_dexgrasp.stages.igsl import cluster_probe
    from torchrl_dexgrasp.stages.train import run_vision_recipe, vision_loop_inputs

    monkeypatch.setenv("TORCHRL_DEXGRASP_CACHE", cache["TORCHRL_DEXGRASP_CACHE"])
    # the loop's inputs, as specialist_sweep.py --recipe vision reads them: the same VG_1, clusters and rates
    loop_cfg = [a for a in proc.args[2:] if not a.startswith(("hydra.run.dir", "resume"))]
    configs.register()
    with initialize_config_dir(str(ROOT / "recipes" / "config" / "vision"), version_base=None):
        inputs = vision_loop_inputs(configs.to_object(compose("vision", overrides=loop_cfg), "vision"))
    assert policy_std(inputs.start.actor) == pytest.approx(teacher_std) and inputs.stage.prepare is not None
    _, labels = inputs.stage.cluster(inputs.start.actor, inputs.igsl.clusters, inputs.igsl.seed)
    assert [int((labels == k).sum()) for k in range(2)] == second["loop"]["cluster_sizes"]
    rates = [inputs.on_entries(inputs.start.actor, p)["success_held"] for p in cluster_probe(labels, inputs.igsl)[1]]
    assert rates == second["loop"]["initial"]["per_cluster_held"]
    # its refusals before any work, in-process
    other = [f"teachers={sg1}", *tasks[:-1]]  # the default root force
    narrower = [f"teachers={sg1}", *tasks, "cloud.resolution=8", "cloud.num_points=32", "model.hidden=[8]", "loop=true",
                f"start={run}"]  # fmt: skip
    for args, message in ((tasks, "teachers="), (other, "another scene (root_force=300"),
                          ([*other, f"start={run}"], "skips its distillation: it starts the vision loop (loop=true)"),
                          (narrower, "is not the student these settings build (model.*")):  # fmt: skip
        got = _refusal("vision", configs.VisionRecipeConfig, "vision", args,
                       then=lambda cfg, raw: run_vision_recipe(cfg, raw, tmp_path / "refused"))
        assert message in got and "\n" not in got, got
    assert not (tmp_path / "refused").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message of a machine without CUDA")
def test_cuda_learner_without_cuda_says_so(tmp_path):
    proc = _recipe("ppo", f"hydra.run.dir={tmp_path}", "device=cuda")
    assert proc.returncode != 0 and "ppo: device 'cuda': this torch" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "checkpoint.pt").exists()


def test_sac_recipe_trains_and_evaluate_reproduces_its_numbers(tmp_path):
    run = tmp_path / "run"
    proc = _recipe("sac", f"hydra.run.dir={run}", "env.num_envs=8", "collector.total_frames=128", "sac.batch_size=16",
                   "sac.init_random_frames=32", "sac.updates_per_batch=2", "model.hidden=[32]", "logger.backend=csv",
                   "eval.episodes_per_task=2")  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((run / "result.json").read_text())
    assert result["target_entropy"] == -24.0 and result["final"]["frames"] == 128
    proc = _recipe("evaluate", f"hydra.run.dir={tmp_path / 'eval'}", f"policy={run}", "seed=1", "episodes_per_task=2",
                   "video=false")  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    again = json.loads((tmp_path / "eval" / "result.json").read_text())
    assert again["summary"]["train"]["success"] == result["eval"]["train"]["success"]


def test_evaluate_recipe_refuses_unexported_stacked_specialists_in_one_line(tmp_path):
    from torchrl_dexgrasp.modules.specs import mlp_policy_spec, save_policy, stacked_spec

    spec = stacked_spec(mlp_policy_spec(218, 24, hidden=(8,)), 2)
    save_policy(tmp_path / "policy.pt", spec, spec.build())
    proc = _recipe("evaluate", f"hydra.run.dir={tmp_path / 'e'}", f"policy={tmp_path / 'policy.pt'}")
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode != 0 and "2 stacked specialists" in last and "export_specialists" in last


def test_evaluate_recipe_without_a_policy_says_so(tmp_path):
    proc = _recipe("evaluate", f"hydra.run.dir={tmp_path}", f"policy={tmp_path / 'missing'}", "video=false")
    assert proc.returncode != 0 and "evaluate: no policy at" in proc.stderr and "Traceback" not in proc.stderr


def test_loaded_policy_matches_the_trained_one(tmp_path):
    from torchrl.envs import TransformedEnv

    from torchrl_dexgrasp.envs import DexGraspEnv, state_observation
    from torchrl_dexgrasp.objects.builtin import builtin_task
    from torchrl_dexgrasp.runners import CollectorConfig
    from torchrl_dexgrasp.stages.ppo import MLPConfig, train_ppo

    res = train_ppo(lambda: TransformedEnv(DexGraspEnv([builtin_task("box", 0.06)], num_envs=4, seed=0, nthread=1),
                                           state_observation()), tmp_path, collector=CollectorConfig(64, 4),
                    model=MLPConfig(hidden=(16,)), progress=False)  # fmt: skip
    loaded = load_policy(tmp_path)
    for (k, a), b in zip(res.algorithm.actor.state_dict().items(), loaded.actor.state_dict().values()):
        assert torch.equal(a, b), k
    assert dataclasses.asdict(policy_scene(tmp_path)) == dataclasses.asdict(configs.scene_from(None))


def test_ppo_recipe_with_the_latent_in_the_state(tmp_path):
    """env.latent puts z = E(P_0) (and the size) in the state; the policy file carries the encoder, so
    it is evaluated through the same observation stack with no other file."""
    from torchrl_dexgrasp.modules.pointnet import PointNetEncoder, save_encoder

    torch.manual_seed(0)
    save_encoder(PointNetEncoder(), tmp_path / "encoder.pt")
    run = tmp_path / "run"
    proc = _recipe("ppo", f"hydra.run.dir={run}", *TINY, "eval.episodes_per_task=2",
                   f"env.latent={tmp_path}/encoder.pt")
    assert proc.returncode == 0, proc.stderr[-3000:]
    (tmp_path / "encoder.pt").unlink()
    policy = load_policy(run / "policy.pt")
    assert policy.spec.kwargs["obs_dim"] == 218 + 64 + 1
    assert [e["name"] for e in policy.spec.observation] == ["object_point_cloud", "geometry_feature",
                                                             "state_observation"]  # fmt: skip
    proc = _recipe("evaluate", f"hydra.run.dir={tmp_path / 'eval'}", f"policy={run}", "seed=1",
                   "episodes_per_task=2", "video=false")  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((run / "result.json").read_text())
    again = json.loads((tmp_path / "eval" / "result.json").read_text())
    assert again["summary"]["train"]["success"] == result["eval"]["train"]["success"]


def test_committed_policies_load_safely_with_their_scene():
    """Every shipped policy rebuilds from its file alone, in the scene it was trained in."""
    files = sorted((ROOT / "benchmarks" / "results" / "policies").glob("*.pt"))
    assert files
    for path in files:
        raw = torch.load(path, weights_only=True)
        assert raw["meta"]["scene"] is not None and raw["meta"]["frames"] > 0, path.name
        policy = load_policy(path)
        assert policy_scene(path).root_force == raw["meta"]["scene"]["root_force"]
        from torchrl.envs import TransformedEnv

        from torchrl_dexgrasp.envs import DexGraspEnv

        env = TransformedEnv(DexGraspEnv(num_envs=1, seed=0, nthread=1), policy.make_transform())
        td = env.reset()
        if policy.spec.builder == "stacked_actor_critic":  # exported specialists: each sample names its member
            td["member"] = torch.zeros(1, dtype=torch.long)
        elif "obs_dim" in policy.spec.kwargs:  # a state MLP (a vision student reads the cloud and R_t)
            assert td["observation"].shape[-1] == policy.spec.kwargs["obs_dim"]
        assert policy.actor(td)["action"].shape == (1, 24), path.name
