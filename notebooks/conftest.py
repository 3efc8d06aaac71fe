"""pytest's view of the notebooks folder: nbval (``--nbval-lax``) collects the committed chapter notebooks here.

``drafts/`` holds chapter notebooks whose study's data has not landed yet; they are executed with papermill by their
own tests (``tests/test_dops_notebook.py``), never compared by nbval, which would compare outputs they do not have.
"""

collect_ignore = ["drafts"]
