// raiden review console: keyboard shortcuts and the frame scrubbers. No framework.
"use strict";

(function () {
  function frameUrl(template, frame) {
    return template.replace("FRAME", String(frame));
  }

  // One request in flight per picture, and the latest frame asked for wins: dragging the
  // scrubber over 900 frames asks for the frame under it when the previous one has arrived,
  // not for every frame passed (each depth frame is coloured on the server). While a
  // picture loads, the one before stays on screen; `data-frame` is the frame it shows once
  // it has loaded (`complete`), `aria-busy` says it is still loading.
  function settle(img) {
    img.removeAttribute("aria-busy");
    var wanted = img.dataset.wanted;
    if (wanted && wanted !== img.getAttribute("src")) { request(img, wanted, img.dataset.wantedFrame); }
  }

  var STALLED_MS = 10000;  // a load that never ends does not freeze the scrubber

  function request(img, url, frame) {
    img.setAttribute("aria-busy", "true");
    img.dataset.since = String(Date.now());
    img.src = url;
    img.dataset.frame = frame;
    img.alt = img.alt.replace(/\d+$/, frame);
  }

  function load(img, url, frame) {
    img.dataset.wanted = url;
    img.dataset.wantedFrame = String(frame);
    if (img.getAttribute("src") === url) { return; }
    var busy = img.getAttribute("aria-busy") === "true";
    if (busy && Date.now() - Number(img.dataset.since || 0) < STALLED_MS) { return; }
    request(img, url, String(frame));
  }

  function watch(img) {
    img.addEventListener("load", function () { settle(img); });
    img.addEventListener("error", function () { settle(img); });
    if (!img.complete) {  // still loading frame 0
      img.setAttribute("aria-busy", "true");
      img.dataset.since = String(Date.now());
    }
  }

  // Every camera's scrubber moves every camera (their frames share one grid) and the
  // cursor on every plot.
  function showFrame(frame) {
    document.querySelectorAll("section.camera").forEach(function (section) {
      var frames = Number(section.dataset.frames);
      var f = Math.max(0, Math.min(frames - 1, frame));
      var rgb = section.querySelector("img.rgb-main");
      var depth = section.querySelector("img.depth-main");
      if (rgb) { load(rgb, frameUrl(section.dataset.rgb, f), f); }
      if (depth && section.dataset.depth) { load(depth, frameUrl(section.dataset.depth, f), f); }
      var slider = section.querySelector("input.scrubber");
      if (slider && Number(slider.value) !== f) { slider.value = String(f); }
      var label = section.querySelector("output.frame-label");
      if (label) { label.textContent = "frame " + f + " of " + frames; }
      section.querySelectorAll(".thumb").forEach(function (thumb) {
        thumb.classList.toggle("current", Number(thumb.dataset.frame) === f);
      });
    });
    document.querySelectorAll("svg.plot").forEach(function (svg) {
      var frames = Number(svg.dataset.frames);
      var x = Number(svg.dataset.left) + (frames > 1 ? frame / (frames - 1) : 0) * Number(svg.dataset.width);
      var cursor = svg.querySelector(".cursor");
      if (cursor) { cursor.setAttribute("x1", x); cursor.setAttribute("x2", x); }
    });
  }

  function currentFrame() {
    var slider = document.querySelector("input.scrubber");
    return slider ? Number(slider.value) : 0;
  }

  // "start here" / "end here": the keep-range from the scrubber's frame, so trimming an
  // idle start or end needs no typing. The first range's START or the last range's STOP
  // (exclusive: the frame shown is kept) changes; the others stay as typed.
  function setKeep(which) {
    var field = document.querySelector("input[name=keep_ranges]");
    if (!field) { return; }
    var frame = currentFrame();
    var ranges = field.value.split(",").map(function (r) { return r.trim(); }).filter(Boolean);
    if (ranges.length === 0) { ranges = [":"]; }
    var index = which === "start" ? 0 : ranges.length - 1;
    var parts = ranges[index].split(":");
    if (parts.length !== 2) { parts = ["", ""]; }
    if (which === "start") { parts[0] = String(frame); } else { parts[1] = String(frame + 1); }
    ranges[index] = parts[0] + ":" + parts[1];
    field.value = ranges.join(", ");
  }

  function follow(id) {
    var link = document.getElementById(id);
    if (link) { window.location.href = link.href; }
  }

  function press(id) {
    var button = document.getElementById(id);
    if (button && button.form) { button.form.requestSubmit(button); }
  }

  document.addEventListener("DOMContentLoaded", function () {
    document.querySelectorAll("img.rgb-main, img.depth-main").forEach(watch);
    document.querySelectorAll("input.scrubber").forEach(function (slider) {
      slider.addEventListener("input", function () { showFrame(Number(slider.value)); });
    });
    document.querySelectorAll(".strip .thumb").forEach(function (thumb) {
      thumb.addEventListener("click", function () { showFrame(Number(thumb.dataset.frame)); });
    });
    if (document.querySelector("section.camera")) { showFrame(0); }
    var start = document.getElementById("keep-start");
    var stop = document.getElementById("keep-stop");
    if (start) { start.addEventListener("click", function () { setKeep("start"); }); }
    if (stop) { stop.addEventListener("click", function () { setKeep("stop"); }); }
  });

  // Keys that are not typing: a scrubber, a checkbox or a button keeps the shortcuts (a
  // reviewer drags the scrubber, then presses f); a text box, text area or list does not.
  var NOT_TYPING = ["range", "checkbox", "radio", "button", "submit", "reset"];

  function typingIn(target) {
    if (!target) { return false; }
    if (target.tagName === "INPUT") { return NOT_TYPING.indexOf(target.type) < 0; }
    return target.tagName === "TEXTAREA" || target.tagName === "SELECT" || target.isContentEditable;
  }

  document.addEventListener("keydown", function (event) {
    var target = event.target;
    if (event.ctrlKey || event.metaKey || event.altKey || typingIn(target)) { return; }
    switch (event.key) {
      case "j": follow("next-episode"); break;
      case "k": follow("previous-episode"); break;
      case "u": follow("next-unreviewed"); break;
      case "s": press("mark-success"); break;
      case "f": press("mark-failure"); break;
      case "[": setKeep("start"); break;
      case "]": setKeep("stop"); break;
      case "ArrowRight": if (target.type !== "range") { showFrame(currentFrame() + 1); } return;
      case "ArrowLeft": if (target.type !== "range") { showFrame(currentFrame() - 1); } return;
      default: return;
    }
    event.preventDefault();
  });
})();
