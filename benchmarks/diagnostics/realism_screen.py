"""Which realism add-on moves the motion toward the data, before the factorial: the evaluation with add-ons on.

    python benchmarks/diagnostics/realism_screen.py [--weak DIR --weak-scale S] [--critic DIR --critic-scale B]
        [--contacts T] -- <dpa_edge.evaluate arguments, e.g. --num-clips 256 --seed 7 --methods sine mdpa
        --share-matched --quiet --json out.json>

Runs `python -m dpa_edge.evaluate` with every row's sampler and guider given the add-ons (the same for every
method): a weak twin (`dpa_guidance.weak.autoguided`), a critic (`critic_scale`: M-DPA's linear term, the
schedules' discriminator guidance), the foot-contact projection at timesteps <= T (`dpa_edge.generation.contacts`,
after the rotation projection). A screen at one seed and no matched pace: the factorial decides.
"""
import argparse
import sys

from dpa_edge import evaluate
from dpa_edge.evaluation import compare, generate
from dpa_edge.generation.sampler import make_model_fn
from dpa_edge.model.pretrained import load_pretrained
from dpa_guidance.weak import autoguided

cut = sys.argv.index("--") if "--" in sys.argv else len(sys.argv)
ours, theirs = sys.argv[1:cut], sys.argv[cut + 1:]
parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--weak")
parser.add_argument("--weak-scale", type=float, default=0.0)
parser.add_argument("--critic")
parser.add_argument("--critic-scale", type=float, default=0.0)
parser.add_argument("--contacts", type=float, help="project the feet at timesteps <= this")
args = parser.parse_args(ours)
weak = load_pretrained(args.weak).model if args.weak else None
critic = None
if args.critic:
    from dpa_edge.generation.motion_critic import MotionCritic

    critic = MotionCritic.from_pretrained(args.critic).eval()
plain_sampler, plain_guidance = generate.make_sampler, generate.make_guidance


def make_sampler(model, normalizer, config):
    sampler = plain_sampler(model, normalizer, config)
    if weak is not None:
        sampler.model_fn = autoguided(sampler.model_fn, make_model_fn(weak), args.weak_scale)
    if critic is not None:
        sampler.critic_fn = lambda x0, t: critic(x0.float(), t)
    if args.contacts is not None:
        from dpa_edge.generation.contacts import foot_contact_projection

        project, rotations = foot_contact_projection(normalizer, sampler.overlap), sampler.denoised_fn
        sampler.denoised_fn = lambda x0, t: project(rotations(x0)) if float(t) <= args.contacts else rotations(x0)
    return sampler


def make_guidance(*a, **k):
    guidance = plain_guidance(*a, **k)
    if critic is not None:
        guidance.register_to_config(critic_scale=args.critic_scale)
    return guidance


compare.make_sampler = generate.make_sampler = make_sampler  # compare calls the name it imported
generate.make_guidance = make_guidance
sys.exit(evaluate.main(theirs))
