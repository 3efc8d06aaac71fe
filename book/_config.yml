# Jupyter Book 1.x configuration of the otta book. `otta site` (make site) copies this folder into build/book/,
# adds the landing page, the chapter pages (the committed executed notebooks, never re-executed) and _toc.yml,
# and builds the HTML into site/. Everything the pages load is in the built folder: no request leaves the machine.
title: "Efficient Adaptation of RL Agents to Sudden Environmental Change"
author: "the otta developers"
copyright: ""
only_build_toc_files: true
exclude_patterns: [_build, "**.ipynb_checkpoints"]

# the bibliography (sphinxcontrib-bibtex, offline): "{cite:p}`key`" reads "[Hafner et al., 2021]" and links to the
# key's entry on the References page (bibliography.md, written by `otta site`)
bibtex_bibfiles: [references.bib]
bibtex_reference_style: author_year

execute:
  execute_notebooks: "off"   # the committed notebooks are already executed

html:
  use_repository_button: false
  use_issues_button: false
  use_edit_page_button: false
  use_download_button: false
  use_multitoc_numbering: false
  home_page_in_navbar: true
  extra_footer: ""
  comments:
    hypothesis: false
    utterances: false

launch_buttons:
  notebook_interface: classic
  binderhub_url: ""
  jupyterhub_url: ""
  thebe: false
  colab_url: ""

parse:
  myst_enable_extensions: [colon_fence, deflist, html_image]

sphinx:
  config:
    html_show_sphinx: false
    html_show_copyright: false
    html_show_sourcelink: false
    html_copy_source: false
    html_static_path: [_static]
    html_css_files: [otta.css]
    html_js_files: [otta-lightbox.js]
    html_favicon: _static/favicon.svg
    html_context:
      default_mode: auto   # follows the reader's system setting (light or dark)
    html_last_updated_fmt: ""
    # figures are numbered per chapter page by `otta site` (Sphinx would number them across the whole book)
    numfig: false
    nb_render_markdown_format: myst
    nb_merge_streams: true
    # equations: MathJax 3 from the site itself (`otta site` copies it into _static/mathjax/ from the
    # sphinx-mathjax-offline package), never from a CDN; Sphinx adds it only to a page that has equations. No
    # context menu: its accessibility explorer would fetch the speech rule engine's data from a CDN
    mathjax_path: mathjax/tex-svg.js
    mathjax3_config:
      options: {enableMenu: false}
    # the bibliography: author-year citations, entries as the "plain" style writes them, each with a stable id
    # (cite-KEY) that the book's HTML tables link to
    bibtex_reference_style: author_year
    bibtex_default_style: otta  # "plain", each entry labelled as the text cites it (book/_ext)
    bibtex_cite_id: "cite-{key}"
    # search snippets come from the text index the book's extension writes (otta-search.js); Sphinx's own would
    # fetch every result's page, which a page opened from file:// cannot do
    html_show_search_summary: false
    nb_ipywidgets_js: {}
    html_theme_options:
      search_bar_text: "Search the book…"
      # one search field, the sidebar's: the theme also puts one in the header bar above it (two boxes, one dialog)
      navbar_persistent: []
      use_download_button: false
      use_fullscreen_button: true
      show_prev_next: true
      show_navbar_depth: 1
      navigation_with_keys: false
      footer_content_items: []
      extra_footer: ""
      icon_links: []
      analytics: {}
      launch_buttons: {}
  local_extensions:
    otta_book: _ext
