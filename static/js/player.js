// A clip player: the video (when the clip has one and the browser can play it) with the clip's
// skeletons drawn over it, kept in step by frame number. Without a video it plays the skeletons alone.
import { h, icon } from "./ui.js";
import { containRect, drawPeople, fitCanvas, peopleAt, sequenceFrames } from "./skeleton.js";

export class Player {
  constructor({ clip, seq, videoUrl, onFrame }) {
    this.clip = clip;
    this.seq = seq;
    this.fps = Number(clip.fps || seq.fps || 25) || 25;
    this.frames = Math.max(Number(clip.frames || 0), sequenceFrames(seq), 1);
    this.width = Number(seq.width || clip.width || 640);
    this.height = Number(seq.height || clip.height || 480);
    this.frame = 0;
    this.playing = false;
    this.onFrame = onFrame || (() => {});
    this.listeners = [];
    this.note = h("div", { class: "player-note", hidden: true });
    this.canvas = h("canvas", { class: "overlay" });
    this.stage = h("div", { class: "stage", style: { aspectRatio: `${this.width} / ${this.height}` } });
    this.video = null;
    if (clip.has_video && videoUrl) {
      this.video = h("video", { preload: "auto", playsInline: true, muted: true, src: videoUrl });
      this.video.muted = true;
      this.stage.append(this.video);
      this.video.addEventListener("error", () => this.#noVideo("the browser cannot play this clip's video (codec or missing file); showing the skeletons alone"));
      // While paused the player's frame is the truth: a seek made before the video had loaded is
      // applied once it has, and a late 'seeked' never moves the frame back.
      this.video.addEventListener("loadedmetadata", () => {
        if (this.frame > 0) this.video.currentTime = (this.frame + 0.5) / this.fps;
        this.draw();
      });
      this.video.addEventListener("seeked", () => this.draw());
      this.video.addEventListener("ended", () => this.pause());
    } else {
      this.stage.classList.add("no-video");
    }
    this.stage.append(this.canvas, this.note);
    this.playBtn = h("button", { class: "btn icon", title: "Play / pause (space)", onclick: () => this.toggle(), "aria-label": "play" }, icon("play"));
    this.counter = h("span", { class: "counter mono" });
    this.speed = h("select", { title: "Playback speed", onchange: () => this.#setRate() },
      ...[0.25, 0.5, 1, 2].map((r) => h("option", { value: r, selected: r === 1 }, `${r}×`)));
    this.scrub = h("input", { type: "range", min: 0, max: this.frames - 1, value: 0, step: 1, class: "scrub", "aria-label": "frame" });
    this.scrub.addEventListener("input", () => this.seek(Number(this.scrub.value)));
    this.controls = h("div", { class: "player-controls" },
      h("button", { class: "btn icon", title: "Previous frame (←)", onclick: () => this.step(-1), "aria-label": "previous frame" }, icon("prev")),
      this.playBtn,
      h("button", { class: "btn icon", title: "Next frame (→)", onclick: () => this.step(1), "aria-label": "next frame" }, icon("next")),
      this.scrub, this.counter, this.speed);
    this.root = h("div", { class: "player" }, this.stage, this.controls);
    this.resizeObs = new ResizeObserver(() => this.draw());
    this.resizeObs.observe(this.stage);
    this.#updateCounter();
    requestAnimationFrame(() => this.draw());
  }

  #noVideo(reason) {
    if (this.video) {
      this.video.remove();
      this.video = null;
    }
    this.stage.classList.add("no-video");
    this.note.textContent = reason;
    this.note.hidden = false;
    this.draw();
  }

  #setRate() {
    if (this.video) this.video.playbackRate = Number(this.speed.value);
    if (this.playing && !this.video) { this.t0 = performance.now(); this.f0 = this.frame; }
  }

  #syncFromVideo(mediaTime) {
    if (!this.video) return;
    const t = mediaTime ?? this.video.currentTime;
    const f = Math.min(this.frames - 1, Math.max(0, Math.floor(t * this.fps + 1e-4)));
    this.#setFrame(f);
  }

  #setFrame(f) {
    if (f === this.frame) return;
    this.frame = f;
    this.#updateCounter();
    this.onFrame(f);
  }

  #updateCounter() {
    const secs = this.frame / this.fps;
    // frames count from 0, as the timeline, the segments and the API do
    this.counter.textContent = `frame ${this.frame} of 0–${this.frames - 1}  ${secs.toFixed(2)} s`;
    if (document.activeElement !== this.scrub) this.scrub.value = String(this.frame);
    this.root?.classList.toggle("is-playing", this.playing);
    if (this.playBtn) { this.playBtn.replaceChildren(icon(this.playing ? "pause" : "play")); this.playBtn.setAttribute("aria-label", this.playing ? "pause" : "play"); }
  }

  draw() {
    const { ctx, w, h: hh } = fitCanvas(this.canvas);
    ctx.clearRect(0, 0, w, hh);
    const rect = containRect(this.width, this.height, w, hh);
    if (!this.video) {
      ctx.fillStyle = "#1d2330";
      ctx.fillRect(rect.x, rect.y, rect.w, rect.h);
    }
    drawPeople(ctx, peopleAt(this.seq, this.frame), this.seq.joint_set, rect, this.width, this.height, { labels: this.labelsAt?.(this.frame) });
  }

  #loop = (now, meta) => {
    if (!this.playing) return;
    if (this.video) {
      this.#syncFromVideo(meta && meta.mediaTime !== undefined ? meta.mediaTime : undefined);
      this.draw();
      if (this.video.requestVideoFrameCallback) this.video.requestVideoFrameCallback(this.#loop);
      else requestAnimationFrame(this.#loop);
    } else {
      const rate = Number(this.speed.value);
      const f = this.f0 + Math.floor(((performance.now() - this.t0) / 1000) * this.fps * rate);
      if (f >= this.frames) { this.#setFrame(this.frames - 1); this.pause(); this.draw(); return; }
      this.#setFrame(f);
      this.draw();
      requestAnimationFrame(this.#loop);
    }
  };

  play() {
    if (this.playing) return;
    if (this.frame >= this.frames - 1) this.seek(0);
    this.playing = true;
    if (this.video) {
      this.video.playbackRate = Number(this.speed.value);
      this.video.play().catch(() => { this.playing = false; this.#updateCounter(); });
      if (this.video.requestVideoFrameCallback) this.video.requestVideoFrameCallback(this.#loop);
      else requestAnimationFrame(this.#loop);
    } else {
      this.t0 = performance.now();
      this.f0 = this.frame;
      requestAnimationFrame(this.#loop);
    }
    this.#updateCounter();
  }

  pause() {
    if (!this.playing && (!this.video || this.video.paused)) return;
    this.playing = false;
    if (this.video) {
      this.video.pause();
      this.#syncFromVideo();
    }
    this.#updateCounter();
    this.draw();
  }

  toggle() { if (this.playing) this.pause(); else this.play(); }

  seek(f) {
    f = Math.min(this.frames - 1, Math.max(0, Math.round(f)));
    if (this.playing) this.pause();
    if (this.video) this.video.currentTime = (f + 0.5) / this.fps;
    this.frame = -1;
    this.#setFrame(f);
    this.draw();
  }

  step(d) { this.seek(this.frame + d); }

  destroy() {
    this.playing = false;
    this.resizeObs.disconnect();
    if (this.video) { this.video.pause(); this.video.removeAttribute("src"); this.video.load(); }
  }
}
