#!/usr/bin/env python3
"""hostile_e57.py OUT.e57 --kind bomb|deep|wide - a valid E57 (pages, CRCs, one small scan)
whose XML section is hostile: `bomb`, a billion-laughs entity expansion in a DTD (10 levels of
10 references: 10^10 copies if expanded); `deep`, 100,000 nested elements inside the scan's
structure; `wide`, 2,000,000 sibling elements (a 50 MB XML section). Written with the
fixtures' own E57 writer (fixtures/formats.py). Prints one JSON line: kind, bytes.
"""
import argparse, json, os, sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "fixtures"))
import formats  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--kind", choices=["bomb", "deep", "wide"], required=True)
    a = ap.parse_args()
    w = formats.E57Writer("{hostile-" + a.kind + "}")
    fields = [("cartesianX", "double", 0, 0), ("cartesianY", "double", 0, 0), ("cartesianZ", "double", 0, 0)]
    rows = [(0.1 * i, 0.2 * i, 0.3 * i) for i in range(16)]
    extra = ""
    if a.kind == "deep":
        n = 100_000
        extra = '<nest type="Structure">' * n + "</nest>" * n + "\n"
    elif a.kind == "wide":
        extra = '<n type="Integer">1</n>' * 2_000_000 + "\n"
    w.add_scan("{scan-0}", "scan 0", (1, 0, 0, 0), (0, 0, 0), fields, rows, extra_xml=extra)

    def bomb(xml):
        ents = ['<!ENTITY lol0 "lol">'] + [
            f'<!ENTITY lol{k} "' + f"&lol{k - 1};" * 10 + '">' for k in range(1, 11)
        ]
        head, rest = xml.split("\n", 1)
        dtd = "<!DOCTYPE e57Root [\n" + "\n".join(ents) + "\n]>\n"
        rest = rest.replace(
            "<versionMajor", '<comment type="String">&lol10;</comment>\n<versionMajor', 1
        )
        return head + "\n" + dtd + rest

    w.write(a.out, transform_xml=bomb if a.kind == "bomb" else None)
    print(json.dumps({"kind": a.kind, "bytes": os.path.getsize(a.out)}))


if __name__ == "__main__":
    main()
