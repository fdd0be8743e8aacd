#!/usr/bin/env python3
"""Turn counts from cross/insn-count.c into a cost estimate for the ARM1176 (Pi Zero W).

Input: the ARM binary (for its symbols) and one or two count files written by the plugin. With two
(--base A, then B), it reports B minus A: run B does one more recording than run A, so the difference is
the cost of one fix with the process start-up and the Locator's one-off set-up taken out.
Output (stdout): instructions by class and by top symbols, and cycles/milliseconds at a given clock
under a low and a high cycles-per-instruction model of the ARM1176 and its VFP11 coprocessor.

    python3 cross/insn-profile.py BINARY COUNTS [--base BASE_COUNTS] [--mhz 1000] [--top 25]
"""
import argparse
import bisect
import collections
import subprocess

# (low, high) cycles per instruction on an ARM1176JZF-S. Low: issue cost with everything in cache and no
# dependency stalls (ARM1176 TRM, VFP11 TRM). High: a pessimistic average with load-use and VFP latency
# stalls (VFP11 add/mul latency 8 cycles, so a chain of dependent float ops runs at 1 per 8 cycles),
# branch mispredictions and cache misses (16 KB L1 each for code and data).
CYCLES = {
    "alu": (1.0, 1.3),
    "branch": (1.0, 3.0),
    "multiply": (2.0, 4.0),
    "load/store": (1.0, 3.0),
    "load/store multiple": (2.0, 4.0),
    "vfp single arith": (1.0, 8.0),
    "vfp double arith": (2.0, 9.0),
    "vfp single div/sqrt": (15.0, 19.0),
    "vfp double div/sqrt": (29.0, 33.0),
    "vfp load/store": (1.0, 3.0),
    "vfp transfer": (1.0, 4.0),
    "other": (1.0, 2.0),
}


def classify(opcode: int) -> str:
    """Instruction class of one 32-bit ARM-state instruction."""
    if opcode >> 28 == 0xF:
        return "other"  # unconditional space: PLD, CPS, BLX immediate
    bits_27_25 = (opcode >> 25) & 0b111
    coprocessor_vfp = ((opcode >> 9) & 0b111) == 0b101  # coprocessor 10 or 11
    if (opcode >> 24) & 0xF == 0b1110 and coprocessor_vfp:
        if opcode & (1 << 4):
            return "vfp transfer"  # VMOV core<->VFP, VMRS/VMSR
        double = bool(opcode & (1 << 8))
        opc1 = (opcode >> 20) & 0b1011
        is_div = opc1 == 0b1000 and not opcode & (1 << 6)
        is_sqrt = opc1 == 0b1011 and (opcode >> 16) & 0xF == 0b0001 and (opcode >> 6) & 0b11 == 0b11
        if is_div or is_sqrt:
            return "vfp double div/sqrt" if double else "vfp single div/sqrt"
        return "vfp double arith" if double else "vfp single arith"
    if bits_27_25 == 0b110 and coprocessor_vfp:
        return "vfp load/store"
    if bits_27_25 == 0b101:
        return "branch"
    if bits_27_25 == 0b100:
        return "load/store multiple"
    if (opcode >> 26) & 0b11 == 0b01:
        return "load/store"
    if bits_27_25 == 0b000 and (opcode >> 4) & 0xF == 0b1001 and (opcode >> 24) & 0xF == 0:
        return "multiply"
    if bits_27_25 == 0b000 and opcode & (1 << 7) and opcode & (1 << 4) and (opcode >> 5) & 0b11:
        return "load/store"  # LDRH/STRH/LDRSB/LDRD/STRD
    if bits_27_25 == 0b000 and (opcode & 0x0FFFFFF0) == 0x012FFF10:
        return "branch"  # BX
    if bits_27_25 == 0b000 and (opcode & 0x0FFFFFF0) == 0x012FFF30:
        return "branch"  # BLX register
    return "alu"


def read_counts(path):
    counts = {}
    with open(path) as lines:
        for line in lines:
            address, count, opcode = line.split()
            counts[int(address, 16)] = (int(count), int(opcode, 16))
    return counts


def read_symbols(binary):
    listing = subprocess.run(
        ["arm-linux-gnueabihf-nm", "-C", "-n", "--defined-only", binary], check=False, capture_output=True, text=True
    ).stdout
    starts, names = [], []
    for line in listing.splitlines():
        parts = line.split(" ", 2)
        if len(parts) == 3 and parts[1] in "tTwW":
            starts.append(int(parts[0], 16))
            names.append(parts[2])
    return starts, names


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("binary")
    parser.add_argument("counts")
    parser.add_argument("--base", help="counts of a run that does the same minus one recording")
    parser.add_argument("--mhz", type=float, default=1000.0)
    parser.add_argument("--top", type=int, default=25)
    args = parser.parse_args()

    counts = read_counts(args.counts)
    base = read_counts(args.base) if args.base else {}
    starts, names = read_symbols(args.binary)

    by_class = collections.Counter()
    by_symbol = collections.Counter()
    for address in set(counts) | set(base):
        count, opcode = counts.get(address, (0, None))
        base_count, base_opcode = base.get(address, (0, None))
        delta = count - base_count
        if delta == 0:
            continue
        by_class[classify(opcode if opcode is not None else base_opcode)] += delta
        index = bisect.bisect_right(starts, address) - 1
        by_symbol[names[index] if index >= 0 else "?"] += delta

    total = sum(by_class.values())
    print(f"instructions: {total:,}")
    low = high = 0.0
    print(f"{'class':24} {'instructions':>14} {'share':>7}  cycles/insn (low-high)")
    for name, count in by_class.most_common():
        cost_low, cost_high = CYCLES[name]
        low += count * cost_low
        high += count * cost_high
        print(f"{name:24} {count:14,} {100 * count / total:6.1f}%  {cost_low:g}-{cost_high:g}")
    print(f"cycles: {low:,.0f} - {high:,.0f} (CPI {low / total:.2f} - {high / total:.2f})")
    print(f"time at {args.mhz:g} MHz: {low / args.mhz / 1e3:.1f} - {high / args.mhz / 1e3:.1f} ms")
    print(f"\ntop {args.top} symbols:")
    for name, count in by_symbol.most_common(args.top):
        print(f"{count:14,} {100 * count / total:6.1f}%  {name[:150]}")


if __name__ == "__main__":
    main()
