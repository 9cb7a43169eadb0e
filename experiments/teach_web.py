"""The teaching page: ``python -m experiments.teach --web`` (needs gradio: pip install -e '.[ui]').

The page is a view of ``experiments.teaching_session.TeachingSession``, the object that steps the
terminal version too. Pick one of the agents found under ``runs/`` (``--runs``) or type an agent's
folder, choose which of its agents and an episode seed, press Start; then each press of Step feeds
the sentence in the box (empty: silence) and lets the agent act, and Stop ends the episode early.
Every step is appended to the recording folder (``--record-dir``, printed at start-up), checked
before each Start. Each browser tab has its own session.

Everything the page shows that a person typed or a file named (sentences, paths, error messages)
is escaped HTML (``experiments.plain_text``): nothing typed is read as HTML or Markdown, so no
sentence can make the browser fetch anything. The only Markdown is the page's own title.
"""
from __future__ import annotations

import argparse
import html
import ipaddress
import os
import sys
import traceback
from pathlib import Path

from experiments import plain_text
from experiments.error_exit import UsageError, as_one_line, expected_errors
from experiments.teaching_session import (AGENT_LAYOUT, NoSuchAgent, NotAnAgent, TeachingSession, UnusableRecordFolder,
                                          View, WrongEnvironment, find_agents, find_checkpoint)

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")  # the page never calls out

READY = "Pick an agent (or type its folder) and press Start."
NO_SESSION = "No episode is running: pick an agent and press Start."
NO_AGENTS = "None found yet: train one (python -m experiments.rq1), or type an agent's folder on the right."
WORLD_STYLE = 'style="margin:0; padding:0.6em; background:#f4f4f5; overflow:auto"'


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: it may resolve anywhere
        return False


def agent_choices(runs: Path) -> list[str]:
    """The agents found under ``runs``, as the paths the Agent folder box takes."""
    return [str(p) for p in find_agents(runs)]


def start_error(err: Exception) -> str:
    """What a failed Start says, in the page's terms (its boxes, not the command line's flags)."""
    if isinstance(err, NotAnAgent):
        if err.problem == "missing":
            return (f"{err.path} is not a folder. Pick an agent from the list, or type the folder of a "
                    f"trained agent ({AGENT_LAYOUT}) or its checkpoints/ folder.")
        return (f"{err.path} holds no trained agent (no numbered checkpoint folder in it or in "
                f"{err.path / 'checkpoints'}). Pick an agent from the list, or train one first "
                "(python -m experiments.rq1).")
    if isinstance(err, NoSuchAgent):
        return (f"That checkpoint holds {len(err.seeds)} agent(s) (training seeds {err.seeds}): "
                f"choose an agent number between 0 and {len(err.seeds) - 1}.")
    if isinstance(err, WrongEnvironment):
        return (f"The agent in {err.checkpoint} was trained on {err.trained}, but this page was started "
                f"for {err.asked} (--env {err.asked}): pick a {err.asked} agent, or start the page "
                "without --env to teach any agent.")
    if isinstance(err, UnusableRecordFolder):
        return (f"The recording folder {err.path} cannot hold recordings ({err.reason}), so no episode was "
                "started. Make it a folder you can write to, or start the page with --record-dir naming one.")
    return as_one_line(err)


def build_page(base: argparse.Namespace):
    """The gradio Blocks of the page; ``base`` is the parsed command line (its checkpoint, seed and
    agent prefill the form; its env, encoder, task set, cap, top-k and record folder apply)."""
    try:
        import gradio as gr  # the page's optional dependency: the terminal runs without it
    except ImportError as err:
        raise UsageError("--web needs gradio; install it with pip install -e '.[ui]'") from err

    def blank():
        return gr.update(value=None, visible=False), "", "", "", "", ""

    def show(view: View, session: TeachingSession):
        """The page's picture, world, agent panel and transcript for ``view``; the sentence box and
        the last expert hint emptied."""
        return (gr.update(value=view.image, visible=view.image is not None),
                f"<pre {WORLD_STYLE}>{html.escape(view.picture)}</pre>", _choice_html(view), "", "",
                _transcript_html(session.steps))

    def unchanged(session):
        """A failed action's outputs: the episode as it stands, or an empty page without one."""
        return show(session.observe(), session) if session is not None else blank()

    def load(checkpoint, agent, seed, old):
        path = str(checkpoint or "").strip()
        try:
            if not path:
                raise UsageError(f"No agent chosen. Pick one from the list of agents found under {base.runs}, "
                                 f"or type the folder of a trained agent ({AGENT_LAYOUT}).")
            agent = 0 if agent is None else int(agent)
            seed = base.seed if seed is None else int(seed)
            if agent < 0:
                raise UsageError(f"The agent number must be 0 or more, not {agent}.")
            if seed < 0:
                raise UsageError(f"The episode seed must be 0 or more, not {seed}.")
            args = argparse.Namespace(**{**vars(base), "checkpoint": find_checkpoint(Path(path)), "agent": agent})
            same_agent = (old is not None and Path(old.args.checkpoint).resolve() == Path(args.checkpoint).resolve()
                          and old.args.agent == agent)
            session = old if same_agent else TeachingSession(args)  # the same agent is not loaded twice
            view = session.start(seed)  # checks the recording folder before it touches the episode
        except Exception as err:  # a failed Start leaves the episode in progress as it was
            if isinstance(err, (UsageError, *expected_errors())):
                text = start_error(err)
            else:  # a bug: the traceback goes to the server's log, the page says what failed
                traceback.print_exc()
                text = f"Could not load {path}: {type(err).__name__}: {as_one_line(err)}"
            if old is not None and not old.done:
                text += " The episode in progress goes on."
            return (old, _message(text, error=True), *unchanged(old))
        if old is not None and old is not session:
            old.close()
        where = f" Each step is saved in {session.recorder.path}." if session.recorder else ""
        status = (f"Teaching agent {agent} ({session.agent_name}) on {session.args.env}, "
                  f"episode seed {session.seed}.{where}")
        return (session, _message(status), *show(view, session))

    def step(sentence, session):
        if session is None:
            return (None, _message(NO_SESSION, error=True), *blank())
        if session.done:
            return (session, _message("The episode is over; press Start for a new one."), *unchanged(session))
        try:
            said = session.step(sentence or "")["text"]
        except expected_errors() as err:  # RecordingFailed among them: the episode was stopped
            return (session, _message(as_one_line(err), error=True), *unchanged(session))
        view = session.observe()
        said = f'you said "{said}"' if said else "silence"
        status = f"Step {view.t - 1}: {said}; the agent did {view.last_action}."
        if view.done:
            status += " " + _episode_over(view, session)
        return (session, _message(status), *show(view, session))

    def stop(session):
        if session is None or session.done:
            text = NO_SESSION if session is None else "The episode is already over; press Start for a new one."
            return (session, _message(text), *unchanged(session))
        session.stop()
        view = session.observe()
        return (session, _message(f"Stopped. {_episode_over(view, session)}"), *show(view, session))

    def hint(session):
        if session is None:
            return _message(NO_SESSION, error=True)
        return _message(session.expert_hint())

    def refresh_agents(checkpoint):
        choices = agent_choices(base.runs)
        return gr.update(choices=choices, value=checkpoint if checkpoint in choices else None,
                         info=None if choices else NO_AGENTS)

    with gr.Blocks(title="Teach an LTDT agent") as page:
        gr.Markdown("## Teach an agent\nType one sentence of feedback per step; an empty box is silence.")
        session = gr.State(None)
        with gr.Row():
            choices = agent_choices(base.runs)
            agents = gr.Dropdown(choices, value=None, label=f"Agents found under {base.runs}",
                                 info=None if choices else NO_AGENTS, elem_id="agents", scale=3)
            checkpoint = gr.Textbox(value=str(base.checkpoint or ""), label="Agent folder (picked, or typed)",
                                    elem_id="checkpoint", scale=3)
        with gr.Row():
            agent = gr.Number(value=base.agent, precision=0, label="Agent number (0: first training seed)",
                              elem_id="agent-index")
            seed = gr.Number(value=base.seed, precision=0, label="Episode seed", elem_id="seed")
            start = gr.Button("Start", elem_id="start")
            stop_button = gr.Button("Stop", elem_id="stop")
        status = gr.HTML(_message(READY), elem_id="status")
        with gr.Row():
            image = gr.Image(label="What the agent sees", visible=False, elem_id="picture", interactive=False)
            world = gr.HTML(elem_id="world")
        sentence = gr.Textbox(label="Your sentence for this step", elem_id="sentence", lines=1)
        with gr.Row():
            step_button = gr.Button("Step", variant="primary", elem_id="step")
            hint_button = gr.Button("Expert hint", elem_id="hint")
        hint_text = gr.HTML(elem_id="hint-text")
        with gr.Row():
            choice = gr.HTML(elem_id="choice")
            transcript = gr.HTML(elem_id="transcript")

        outputs = [session, status, image, world, choice, sentence, hint_text, transcript]
        # Copied in the browser, at once: a Start pressed right after picking sends the agent picked.
        agents.input(None, [agents], [checkpoint], js="(picked) => picked || ''")
        page.load(refresh_agents, [checkpoint], [agents], show_progress="hidden")  # agents trained since start-up
        start.click(load, [checkpoint, agent, seed, session], outputs)
        stop_button.click(stop, [session], outputs)
        step_button.click(step, [sentence, session], outputs)
        sentence.submit(step, [sentence, session], outputs)
        hint_button.click(hint, [session], [hint_text])
    return page


def _message(text: str, error: bool = False) -> str:
    """One paragraph of the page's own text (escaped: it holds paths and typed sentences)."""
    body = plain_text.html(text)
    return f"<p><strong>Error:</strong> {body}</p>" if error else f"<p>{body}</p>"


def _episode_over(view: View, session: TeachingSession) -> str:
    where = f" Saved in {session.recording}." if session.recording is not None and session.recording.exists() else ""
    return (f"Episode over: return {view.episode_return:g}, success {view.success}, {view.t} steps.{where}"
            " Press Start for another.")


def _choice_html(view: View) -> str:
    """Step, task, and what the agent did with its most likely actions."""
    e = plain_text.html
    parts = [f"<p><strong>Step {view.t}</strong> — task: {e(view.task)}</p>"]
    if view.last_action is not None:
        parts.append(f"<p>The agent did: <strong>{e(view.last_action)}</strong> (reward {view.reward:g}, "
                     f"return so far {view.episode_return:g})</p>")
    if view.last_top:
        rows = "".join(f"<tr><td>{e(name)}</td><td>{p:.2f}</td></tr>" for name, p in view.last_top)
        parts.append(f"<table><tr><th>most likely actions</th><th>probability</th></tr>{rows}</table>")
    return "\n".join(parts)


def _transcript_html(steps: list[dict]) -> str:
    """The episode so far, one row per step: what was said, what the agent did, its reward."""
    if not steps:
        return ""
    e = plain_text.html
    rows = "".join(
        f"<tr><td>{s['t']}</td><td>{e(s['text']) if s['text'] else '<em>(silence)</em>'}</td>"
        f"<td>{e(s['action_text'])}</td><td>{s['reward']:g}</td><td>{'yes' if s['hints'] else ''}</td></tr>"
        for s in steps)
    return ("<p><strong>Transcript</strong></p><table><tr><th>step</th><th>you said</th><th>agent did</th>"
            f"<th>reward</th><th>hint seen</th></tr>{rows}</table>")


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
