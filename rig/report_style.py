"""The look of the standalone HTML reports (the diagnosis report, the commissioning report): one
style sheet, so that they read alike."""

CSS = """
body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
h1{font-size:1.5em} h2{font-size:1.2em;margin-top:2em;border-bottom:1px solid #ccc}
.verdict{font-size:1.3em;padding:.6em 1em;background:#eef5ff;border-left:5px solid #1f77b4}
.para{font-size:1.05em;line-height:1.5}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em} td,th{border:1px solid #ccc;padding:.25em .5em;text-align:right}
th{background:#f4f4f4} td:first-child,td:nth-child(2){text-align:left}
table.sig td{text-align:center} td.off{background:#fff0e0}
tr.selected{background:#e8f7e8} tr.runner-up{background:#fbfbe8}
small{color:#666}
"""
