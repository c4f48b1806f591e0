"""The studio's panel: every widget, laid out in five tabs (Run, Playback, Reactive, SIG edges,
Library). Built once per server (viser's GUI is shared by every tab of the browser); the app
wires the callbacks."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser

from interagent.rules import GAP_RANGE, LEAD_BEFORE_ACT_S, REST_GAP
from interagent.sig_edges import BODY_PARTS
from ui.variants import VariantStore, make_hint

NO_CHECKPOINT = "(no checkpoint)"
PIN_CHOICES = {"nobody": None, "agent 0": 0, "agent 1": 1}
PUSH_MPS = 1.2
"""The push buttons' shove (m/s, sideways) the studio opens with."""


@dataclass
class StudioGui:
    # run
    variant: viser.GuiDropdownHandle
    compare: viser.GuiCheckboxHandle
    variant_b: viser.GuiDropdownHandle
    prompt: viser.GuiTextHandle
    guidance: viser.GuiSliderHandle
    temperature: viser.GuiSliderHandle
    onset_s: viser.GuiSliderHandle
    onset_guidance: viser.GuiSliderHandle
    lead_in: viser.GuiSliderHandle
    lead_before_act: viser.GuiCheckboxHandle
    start_gap: viser.GuiSliderHandle
    gap_from_prompt: viser.GuiCheckboxHandle
    guard: viser.GuiCheckboxHandle
    run: viser.GuiButtonHandle
    examples: viser.GuiDropdownHandle
    recent: viser.GuiDropdownHandle
    status: viser.GuiMarkdownHandle
    loading: viser.GuiProgressBarHandle
    figures: viser.GuiMarkdownHandle
    # playback
    play: viser.GuiButtonHandle
    step: viser.GuiButtonHandle
    reset: viser.GuiButtonHandle
    replay: viser.GuiButtonHandle
    frame: viser.GuiSliderHandle
    speed: viser.GuiSliderHandle
    follow: viser.GuiCheckboxHandle
    push_mps: viser.GuiSliderHandle
    push0: viser.GuiButtonHandle
    push1: viser.GuiButtonHandle
    save: viser.GuiButtonHandle
    episode_file: viser.GuiDropdownHandle
    load: viser.GuiButtonHandle
    record: viser.GuiButtonHandle
    # reactive
    pin_agent: viser.GuiDropdownHandle
    pin_clip: viser.GuiDropdownHandle
    pin_apply: viser.GuiButtonHandle
    # edges
    edges_shown: viser.GuiCheckboxHandle
    edges_top_k: viser.GuiSliderHandle
    edges_agent: viser.GuiDropdownHandle
    edges_layer: viser.GuiDropdownHandle
    edges_head: viser.GuiDropdownHandle
    mass_plot: viser.GuiUplotHandle
    # library
    kind: viser.GuiDropdownHandle
    clip: viser.GuiDropdownHandle
    info: viser.GuiMarkdownHandle
    texts: viser.GuiMarkdownHandle
    frame_pair: viser.GuiButtonHandle


PICK = "(pick one)"
"""The heading the Examples and Recent menus rest on (a pick puts its prompt in the field)."""


def kind_of(clip_id: str) -> str:
    """Library ids are <kind>_<index>; anything else is its own kind."""
    head, _, tail = clip_id.rpartition("_")
    return head if head and tail.isdigit() else clip_id


def episode_files(folder: Path) -> list[str]:
    """The saved episodes in `folder`, newest first."""
    return sorted((p.name for p in folder.glob("*.npz")), reverse=True) if folder.is_dir() else []


def no_checkpoint_message(variants: VariantStore) -> str:
    return f"**No Inter-DiT checkpoint** in `{variants.folder}`: {make_hint('sig3')}."


def edge_choice(gui: StudioGui) -> dict:
    """Which kept edges the SIG edges tab asks for: IG layer, head (None: the mean) and agents."""
    agents = {"both": (0, 1), "agent 0": (0,), "agent 1": (1,)}[gui.edges_agent.value]
    head = gui.edges_head.value
    return {"layer": 0 if gui.edges_layer.value == "window" else 1, "head": None if head == "mean" else int(head), "agents": agents}


def build_gui(g: viser.GuiApi, ids: list[str], examples: list[str], variants: VariantStore, frames: int, files: list[str],
              gap_from_prompt: bool = False) -> StudioGui:  # fmt: skip
    """Lay the panel out (one long function: the order of the calls is the order on the page).
    `frames` is the first clip's length, `files` the saved episodes; `gap_from_prompt` the
    *Start gap from the prompt* switch's first state."""
    g.configure_theme(control_width="large", dark_mode=False)
    names = variants.names()
    none = NO_CHECKPOINT
    kinds = ["all"] + sorted({kind_of(i) for i in ids})
    tabs = g.add_tab_group()
    with tabs.add_tab("Run", viser.Icon.PLAYER_PLAY):
        variant = g.add_dropdown("Variant", names or [none], initial_value=(names or [none])[0], hint="the Inter-DiT checkpoint that drives the pair")
        compare = g.add_checkbox("Side by side", initial_value=False, hint="run variant B next to A: same prompt, same seed, in sync")
        variant_b = g.add_dropdown("Variant B", names or [none], initial_value=(names[1] if len(names) > 1 else (names or [none])[0]))
        prompt = g.add_text("Prompt", initial_value="", hint="what the two people do, e.g. 'two people shake hands.'")
        own = variants.guidance(names[0]) if names else 7.0
        guidance = g.add_slider("Guidance", min=1.0, max=12.0, step=0.5, initial_value=own,
                                hint="classifier-free guidance: higher acts the prompt out more and falls more often, lower stands steadier")  # fmt: skip
        temperature = g.add_slider("Temperature", min=0.0, max=1.5, step=0.05, initial_value=1.0,
                                   hint="scale of the sampler's starting noise: 1 samples the model's distribution, 0 its one steadiest window "
                                        "(steadier with the +tracked variants, and livelier at 1)")  # fmt: skip
        own_onset = variants.onset(names[0]) if names else (0.0, 1.0)
        onset_s = g.add_slider("Onset (s)", min=0.0, max=2.0, step=0.1, initial_value=own_onset[0],
                               hint="the prompt's first seconds sample with more DDIM steps and the onset's guidance, so that the pair "
                                    "commits to the act from a standing start (0: no onset); from the run's next sampling")  # fmt: skip
        onset_guidance = g.add_slider("Onset guidance", min=1.0, max=12.0, step=0.5, initial_value=own_onset[1],
                                      hint="classifier-free guidance within the onset: higher commits harder and falls more often")  # fmt: skip
        lead_in = g.add_slider("Lead-in (s)", min=0.0, max=2.0, step=0.25, initial_value=variants.lead_in(names[0]) if names else 0.0,
                               hint="each prompt's first seconds the tracker follows a training clip of its kind, then the model drives "
                                    "(0: none); within 1.5 s the clip alone acts out half of the kinds, so the acting is then the data's; "
                                    "from the next Run")  # fmt: skip
        lead_before_act = g.add_checkbox("Lead-in ends before the act", initial_value=False,
                                         hint=f"each lead-in also stops {LEAD_BEFORE_ACT_S:g} s before its clip first acts the kind out "
                                              "(its interaction test), so that the act itself is the model's; from the next Run")  # fmt: skip
        start_gap = g.add_slider("Start gap (m)", min=GAP_RANGE[0], max=GAP_RANGE[1], step=0.05, initial_value=REST_GAP,
                                 hint="metres between the two at the start; the live episode starts again there. "
                                      "An approach walk's clips start 2.5-3.2 m apart, a pat on the shoulder 0.5 m")  # fmt: skip
        gap_from_prompt = g.add_checkbox("Start gap from the prompt", initial_value=gap_from_prompt,
                                         hint="an episode's first prompt sets the start gap: where the library's clips of the kind "
                                              "the prompt reads as start (as the evaluation's episodes do)")  # fmt: skip
        guard = g.add_checkbox("Balance guard", initial_value=variants.has_guard(), disabled=not variants.has_guard(),
                               hint="an agent shoved, or about to fall, is held standing by the balance policy until it is steady, "
                                    "then handed back to the model; from the next Run")  # fmt: skip
        run = g.add_button("Run", icon=viser.Icon.PLAYER_PLAY, color="green")
        examples_dd = g.add_dropdown("Examples", [PICK] + examples[:200], initial_value=PICK)
        recent = g.add_dropdown("Recent", ["(none yet)"], initial_value="(none yet)")
        status = g.add_markdown("" if names else no_checkpoint_message(variants))
        loading = g.add_progress_bar(0.0, visible=False, animated=True)
        figures = g.add_markdown("")
    with tabs.add_tab("Playback", viser.Icon.PLAYER_TRACK_NEXT):
        play = g.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
        step = g.add_button("Step", icon=viser.Icon.PLAYER_SKIP_FORWARD, hint="one control step (pauses)")
        reset = g.add_button("Reset", icon=viser.Icon.REFRESH, hint="start the episode again (same seed)")
        replay = g.add_button("Replay", icon=viser.Icon.PLAYER_TRACK_PREV, hint="play the recorded episode again from its start")
        frame = g.add_slider("Timeline", min=0, max=max(frames - 1, 1), step=1, initial_value=0)
        speed = g.add_slider("Speed", min=0.1, max=3.0, step=0.05, initial_value=1.0)
        follow = g.add_checkbox("Follow the pair", initial_value=True,
                                hint="the camera moves along the floor with a live pair that walks or falls out of the middle of the view (its angle and zoom kept)")  # fmt: skip
        push_mps = g.add_slider("Push (m/s)", min=0.1, max=2.0, step=0.1, initial_value=PUSH_MPS,
                                hint="how hard a push shoves the pelvis sideways; the balance policy alone stands 0.9 m/s sideways")  # fmt: skip
        push0 = g.add_button("Push agent 0", icon=viser.Icon.ARROW_BIG_RIGHT, hint="a sideways shove of the strength above")
        push1 = g.add_button("Push agent 1", icon=viser.Icon.ARROW_BIG_RIGHT)
        save = g.add_button("Save episode", icon=viser.Icon.DEVICE_FLOPPY)
        episode_file = g.add_dropdown("Saved episodes", files or ["(none saved)"], initial_value=(files or ["(none saved)"])[0])
        load = g.add_button("Load episode", icon=viser.Icon.FOLDER_OPEN)
        record = g.add_button("Record video", icon=viser.Icon.VIDEO, hint="save the episode and render it as an MP4 (data/videos), edges drawn when shown")
    with tabs.add_tab("Reactive", viser.Icon.LINK):
        g.add_markdown("Pin one agent to a clip: it replays the clip (drawn grey), the other reacts to the prompt.")
        pin_agent = g.add_dropdown("Pin", tuple(PIN_CHOICES), initial_value="nobody")
        pin_clip = g.add_dropdown("Pinned clip", ["last episode"] + ids, initial_value=ids[0])
        pin_apply = g.add_button("Apply pin", icon=viser.Icon.PIN)
    with tabs.add_tab("SIG edges", viser.Icon.CHART_DOTS):
        edges_shown = g.add_checkbox("Show edges", initial_value=True, hint="kept interaction-graph edges, weighted by attention")
        edges_top_k = g.add_slider("Edges (top-k)", min=1, max=200, step=1, initial_value=40)
        edges_agent = g.add_dropdown("Edges of", ("both", "agent 0", "agent 1"), initial_value="both")
        edges_layer = g.add_dropdown("Layer", ("window", "history"), initial_value="window", hint="IG attention of the predicted window or of the history")
        edges_head = g.add_dropdown("Head", ("mean", "0", "1", "2", "3"), initial_value="mean")
        t = np.zeros(1)
        mass_plot = g.add_uplot(
            (t, t, t, t), (viser.uplot.Series(label="time (s)"), *(viser.uplot.Series(label=k, stroke=c, width=2) for k, c in
             zip(BODY_PARTS, ("#7a5", "#37c", "#c53")))), title="share of kept weight on the partner's body parts",
            scales={"x": viser.uplot.Scale(time=False), "y": viser.uplot.Scale(range=(0.0, 1.0))}, aspect=1.6,
        )  # fmt: skip
        g.add_markdown("Edges are drawn while the model drives the pair. Ten seconds into a prompt a blended or tracked variant "
                       "hands the pair to the tracker, which holds it standing: no edges then, until the next prompt.")
    with tabs.add_tab("Library", viser.Icon.BOOKS):
        kind = g.add_dropdown("Kind", kinds, initial_value="all")
        clip = g.add_dropdown("Clip", ids, initial_value=ids[0])
        info = g.add_markdown("")
        texts = g.add_markdown("")
        frame_pair = g.add_button("Frame the pair", icon=viser.Icon.FOCUS_CENTERED)
    return StudioGui(variant, compare, variant_b, prompt, guidance, temperature, onset_s, onset_guidance, lead_in, lead_before_act, start_gap, gap_from_prompt, guard, run, examples_dd, recent, status, loading, figures,
                     play, step, reset, replay, frame, speed, follow, push_mps, push0, push1, save, episode_file, load, record,
                     pin_agent, pin_clip, pin_apply, edges_shown, edges_top_k, edges_agent, edges_layer, edges_head, mass_plot,
                     kind, clip, info, texts, frame_pair)  # fmt: skip
