"""The table of a campaign stopped before all its cases finished (the case files it wrote so far).

    .venv/bin/python benchmarks/campaign_partial_table.py benchmarks/results/CAMPAIGN --cases 20

Writes table_partial.md and table_partial.json next to cases.json and prints the table; `hdlr
campaign ... --resume` finishes the campaign and writes its full table.md.
"""

import argparse
import json
from pathlib import Path

from hdlr.experiments.campaign_table import campaign_table, json_ready, read_campaign


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="the campaign's --out folder")
    parser.add_argument("--cases", type=int, required=True, help="the campaign's number of cases")
    args = parser.parse_args()
    _, header = read_campaign(args.folder)
    rows = [json.loads(p.read_text()) for p in sorted((args.folder / "cases").glob("case_*.json"))]
    table, data = campaign_table(rows, header)
    manifest = args.folder / "campaign.json"
    seed = json.loads(manifest.read_text()).get("seed") if manifest.is_file() else header.get("seed")
    done = [r["case"] for r in rows]
    text = (f"# hdlr campaign (partial: {len(rows)} of {args.cases} cases finished, cases {done}; stopped for "
            f"time, `hdlr campaign ... --resume` finishes it); seed {seed}\n\n"
            "Means and maxima over the successful cases; failures listed apart (the columns as in a full "
            "campaign's table.md).\n\n" + table + "\n")
    (args.folder / "table_partial.md").write_text(text)
    (args.folder / "table_partial.json").write_text(json.dumps(json_ready(data), indent=1) + "\n")
    print(text)


if __name__ == "__main__":
    main()
