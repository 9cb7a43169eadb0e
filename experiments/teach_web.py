"""The teaching page: ``python -m experiments.teach --web`` (needs gradio: pip install -e '.[ui]').

The page is a view of ``experiments.teach.TeachingSession``, the object that steps the terminal
version too: choose an environment, an agent (its checkpoint folder) and an episode seed, press
Start; then each press of Step feeds the sentence in the box (empty: silence) and lets the agent
act. Every step is appended to the recording folder (``--record-dir``, printed at start-up).
Each browser tab has its own session.
"""
from __future__ import annotations

import argparse
import ipaddress
import os
import sys
import traceback
from pathlib import Path

from envs.registry import KNOWN_ENVS
from experiments.common import UsageError, expected_errors, one_line
from experiments.teach import TeachingSession, View, validate

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")  # the page never calls out


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: it may resolve anywhere
        return False


def build_page(base: argparse.Namespace):
    """The gradio Blocks of the page; ``base`` is the parsed command line (its env, checkpoint,
    seed and agent prefill the form; its encoder, task set, cap, top-k and record folder apply)."""
    try:
        import gradio as gr
    except ImportError as err:
        raise UsageError("--web needs gradio; install it with pip install -e '.[ui]'") from err

    def load(env, checkpoint, agent, seed, old):
        if old is not None:
            old.close()
        try:
            if not str(checkpoint or "").strip():
                raise UsageError("no checkpoint given; type a trained agent's directory "
                                 "(runs/<command>-<env>-<preset>/agents/<name>) in the Checkpoint box")
            args = argparse.Namespace(**{**vars(base), "env": env, "checkpoint": Path(str(checkpoint).strip()),
                                         "agent": int(agent or 0)})
            session = TeachingSession(validate(args))
            view = session.start(int(seed or 0))
        except (UsageError, *expected_errors()) as err:
            return (None, f"**Error:** {one_line(err)}", *_blank())
        except Exception as err:  # a page shows the failure; the traceback goes to the server's log
            traceback.print_exc()
            return (None, f"**Error:** could not load {checkpoint}: {type(err).__name__}: {one_line(err)}", *_blank())
        where = f" Recording to `{session.recorder.path}`." if session.recorder else ""
        status = (f"Teaching agent {args.agent} ({session.agent_name}) on {env}, episode seed {session.seed}.{where}")
        return (session, status, *_show(view))

    def step(sentence, session):
        if session is None:
            return (None, "**Error:** load an agent first (Start).", *_blank())
        if session.done:
            return (session, "The episode is over; press Start for a new one.", *_show(session.observe()))
        try:
            session.step(sentence or "")
        except expected_errors() as err:
            return (session, f"**Error:** {one_line(err)}", *_show(session.observe()))
        view = session.observe()
        status = f"Step {view.t - 1} fed {_quote(sentence)}."
        if view.done:
            status += (f" Episode over: return {view.episode_return:g}, success {view.success}, {view.t} steps."
                       " Press Start for another.")
        return (session, status, *_show(view))

    def hint(session):
        return "**Error:** load an agent first (Start)." if session is None else session.expert_hint()

    with gr.Blocks(title="Teach an LTDT agent") as page:
        gr.Markdown("## Teach an agent\nType one sentence of feedback per step; an empty box is silence.")
        session = gr.State(None)
        with gr.Row():
            env = gr.Dropdown(list(KNOWN_ENVS), value=base.env or "toy", label="Environment", elem_id="env")
            checkpoint = gr.Textbox(value=str(base.checkpoint or ""), label="Checkpoint (agent directory)",
                                    elem_id="checkpoint", scale=3)
            agent = gr.Number(value=base.agent, precision=0, label="Agent", elem_id="agent-index")
            seed = gr.Number(value=base.seed, precision=0, label="Episode seed", elem_id="seed")
            start = gr.Button("Start", elem_id="start")
        status = gr.Markdown("Choose an agent and press Start.", elem_id="status")
        with gr.Row():
            image = gr.Image(label="What the agent sees", visible=False, elem_id="picture", interactive=False)
            world = gr.Markdown(elem_id="world")
        agent_md = gr.Markdown(elem_id="choice")
        sentence = gr.Textbox(label="Your sentence for this step", elem_id="sentence", lines=1)
        with gr.Row():
            step_button = gr.Button("Step", variant="primary", elem_id="step")
            hint_button = gr.Button("Expert hint", elem_id="hint")
        hint_md = gr.Markdown(elem_id="hint-text")

        outputs = [session, status, image, world, agent_md, sentence, hint_md]
        start.click(load, [env, checkpoint, agent, seed, session], outputs)
        step_button.click(step, [sentence, session], outputs)
        sentence.submit(step, [sentence, session], outputs)
        hint_button.click(hint, [session], [hint_md])
    return page


def _blank():
    import gradio as gr

    return gr.update(value=None, visible=False), "", "", "", ""


def _show(view: View):
    """The page's picture, world text and agent panel for ``view``; the sentence box and the last
    expert hint emptied."""
    import gradio as gr

    parts = [f"**Step {view.t}** — task: {view.task}"]  # Markdown paragraphs
    if view.last_action is not None:
        parts.append(f"The agent did: **{view.last_action}** (reward {view.reward:g}, "
                     f"return so far {view.episode_return:g})")
    if view.last_top:
        parts.append("\n".join(["| most likely actions | probability |", "|---|---|",
                                 *(f"| {name} | {p:.2f} |" for name, p in view.last_top)]))
    picture = gr.update(value=view.image, visible=view.image is not None)
    return picture, f"```text\n{view.picture}\n```", "\n\n".join(parts), "", ""


def _quote(sentence: str | None) -> str:
    text = (sentence or "").strip()
    return f'"{text}"' if text else "silence"


def host_warning(args: argparse.Namespace) -> str | None:
    """The warning to print when ``--host`` lets other machines reach the page; None on loopback."""
    if is_loopback(args.host):
        return None
    return (f"warning: --host {args.host} serves the page beyond this machine: anyone who can reach "
            f"port {args.port} can load agents from this machine's folders and add recordings to "
            f"{args.record_dir}. Use --host 127.0.0.1 to keep it local.")


def serve(args: argparse.Namespace):
    """Serve the page until interrupted (warns when it is reachable from other machines)."""
    page = build_page(args)
    warning = host_warning(args)
    if warning:
        print(warning, file=sys.stderr, flush=True)
    print(f"Recording teaching episodes to {args.record_dir}", flush=True)
    page.launch(server_name=args.host, server_port=args.port, show_error=True)
