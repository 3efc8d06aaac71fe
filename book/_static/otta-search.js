// Search results with a snippet of each page, offline. Sphinx's search would fetch every result's page for its
// snippet, which a page opened from file:// cannot do; the book switches that off and book/_ext writes the text of
// every page into otta-search-text.js (window.OTTA_SEARCH_TEXT: {docname: {text, sections: {id: [start, end]}}}).
// This script adds to each result the passage of its page (or of its section, for a result that links to one)
// around the first word of the query found there, with the words highlighted as Sphinx highlights them.
(function () {
  "use strict";
  var PAGES = window.OTTA_SEARCH_TEXT || {};
  var CONTEXT = 120; // characters before the word found; the snippet is twice as long, as Sphinx's is

  function queryTerms() {
    var query = new URLSearchParams(window.location.search).get("q") || "";
    var stemmer = typeof Stemmer === "function" ? new Stemmer() : null;
    var terms = [];
    query.toLowerCase().split(/\s+/).forEach(function (word) {
      word = word.replace(/^[-+"']+|["']+$/g, "");
      if (word.length < 2) { return; }
      terms.push(word);
      if (stemmer) {
        var stem = stemmer.stemWord(word);
        if (stem.length > 1 && terms.indexOf(stem) < 0) { terms.push(stem); }
      }
    });
    return terms;
  }

  function snippet(item, terms) {
    var link = item.querySelector("a");
    if (!link || item.querySelector("p.context")) { return; }
    var href = link.getAttribute("href") || "";
    var hash = href.indexOf("#");
    var doc = (hash < 0 ? href : href.slice(0, hash)).replace(/\.html$/, "");
    var page = PAGES[decodeURIComponent(doc)];
    if (!page) { return; }
    var bounds = hash < 0 ? null : page.sections[decodeURIComponent(href.slice(hash + 1))];
    var text = bounds ? page.text.slice(bounds[0], bounds[1]) : page.text;
    var lower = text.toLowerCase();
    var at = -1;
    terms.forEach(function (term) {
      var found = lower.indexOf(term);
      if (found >= 0 && (at < 0 || found < at)) { at = found; }
    });
    var start = Math.max(at - CONTEXT, 0);
    var shown = text.substr(start, 2 * CONTEXT).trim();
    if (!shown) { return; }
    var summary = document.createElement("p");
    summary.className = "context";
    summary.textContent = (start > 0 ? "…" : "") + shown + (start + 2 * CONTEXT < text.length ? "…" : "");
    item.appendChild(summary);
    if (typeof _highlightText === "function") { // sphinx_highlight.js
      terms.forEach(function (term) { _highlightText(summary, term, "highlighted"); });
    }
  }

  function setUp() {
    var results = document.getElementById("search-results");
    if (!results) { return; }
    var terms = queryTerms();
    var fill = function () {
      results.querySelectorAll("li").forEach(function (item) { snippet(item, terms); });
    };
    new MutationObserver(fill).observe(results, {childList: true, subtree: true});
    fill();
  }

  if (document.readyState === "loading") { document.addEventListener("DOMContentLoaded", setUp); } else { setUp(); }
})();
