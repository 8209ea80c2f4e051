"""``betrans play``: a person plays the human paddle of co-pass in the browser against a
trained robot (a run folder, or ``pretrained:NAME``). See docs/play.md.

* ``partner.BrowserPartner``: the person as a co-pass ``Partner`` (waits for the page);
* ``game.Game``: one game, stepped in its own thread through the co-pass core;
* ``server.PlayServer``: the Starlette app (page, ``/api/game``, websocket), ``serve``;
* ``robot``: ``--robot`` resolution (``pretrained:NAME``) and the robot with its latent.

Needs the ``play`` extra (starlette, uvicorn, websockets).
"""
