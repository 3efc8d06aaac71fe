// Click a figure to see it at its full size; click again, or press Escape, to close. Offline: no library.
(function () {
  "use strict";
  function open(img) {
    var box = document.createElement("div");
    box.className = "otta-lightbox";
    box.setAttribute("role", "dialog");
    box.setAttribute("aria-label", img.alt || "figure");
    box.tabIndex = -1;
    var big = document.createElement("img");
    big.src = img.currentSrc || img.src;
    big.alt = img.alt;
    box.appendChild(big);
    function close() {
      document.removeEventListener("keydown", onKey);
      box.remove();
      img.focus();
    }
    function onKey(event) { if (event.key === "Escape") { close(); } }
    box.addEventListener("click", close);
    document.addEventListener("keydown", onKey);
    document.body.appendChild(box);
    box.focus();
  }
  function setUp() {
    document.querySelectorAll("figure.otta-figure img").forEach(function (img) {
      img.classList.add("otta-zoomable");
      img.tabIndex = 0;
      img.title = (img.alt ? img.alt + " — " : "") + "click to enlarge";
      img.addEventListener("click", function () { open(img); });
      img.addEventListener("keydown", function (event) {
        if (event.key === "Enter" || event.key === " ") { event.preventDefault(); open(img); }
      });
    });
  }
  if (document.readyState === "loading") { document.addEventListener("DOMContentLoaded", setUp); } else { setUp(); }
})();
