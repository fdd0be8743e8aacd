/*
 * TCG plugin for qemu-user (API version 1, QEMU 7.2 as in Debian 12) that counts every guest instruction
 * executed and writes one line per executed instruction address: "<hex address> <count> <hex opcode>".
 * The per-address counts let cross/insn-profile.py attribute the total to functions (WAV decoding vs.
 * pipeline) and to instruction classes (VFP, loads/stores, others).
 *
 * Debian ships no qemu-plugin.h, so the few API declarations used are written out below; they match the
 * stable plugin API of QEMU 4.2 to 8.x. Build:
 *     gcc -O2 -shared -fPIC -o /tmp/libinsncount.so cross/insn-count.c
 * Run:
 *     qemu-arm -cpu arm1176 -plugin /tmp/libinsncount.so,out=/tmp/counts.txt <program> <args>
 *
 * Counting is exact per instruction: an inline add is attached to each instruction (not each block), so a
 * block left early (exception, syscall) is not over-counted. Guest kernel work (syscalls) is not counted.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define QEMU_PLUGIN_EXPORT __attribute__((visibility("default")))

typedef uint64_t qemu_plugin_id_t;
typedef struct qemu_info_t qemu_info_t;
struct qemu_plugin_tb;
struct qemu_plugin_insn;
enum qemu_plugin_op { QEMU_PLUGIN_INLINE_ADD_U64 };
typedef void (*qemu_plugin_vcpu_tb_trans_cb_t)(qemu_plugin_id_t id, struct qemu_plugin_tb *tb);
typedef void (*qemu_plugin_udata_cb_t)(qemu_plugin_id_t id, void *userdata);

void qemu_plugin_register_vcpu_tb_trans_cb(qemu_plugin_id_t id, qemu_plugin_vcpu_tb_trans_cb_t cb);
void qemu_plugin_register_atexit_cb(qemu_plugin_id_t id, qemu_plugin_udata_cb_t cb, void *userdata);
size_t qemu_plugin_tb_n_insns(const struct qemu_plugin_tb *tb);
struct qemu_plugin_insn *qemu_plugin_tb_get_insn(const struct qemu_plugin_tb *tb, size_t idx);
uint64_t qemu_plugin_insn_vaddr(const struct qemu_plugin_insn *insn);
const void *qemu_plugin_insn_data(const struct qemu_plugin_insn *insn);
size_t qemu_plugin_insn_size(const struct qemu_plugin_insn *insn);
void qemu_plugin_register_vcpu_insn_exec_inline(struct qemu_plugin_insn *insn, enum qemu_plugin_op op, void *ptr,
                                                uint64_t imm);

QEMU_PLUGIN_EXPORT int qemu_plugin_version = 1;

/* Open-addressing table keyed by guest address, so a re-translated block adds to the same counter. */
struct site {
    uint64_t vaddr;
    uint64_t count;
    uint32_t opcode;
    int used;
};
static struct site *sites;
static size_t capacity = 1u << 20;
static const char *out_path = "insn-counts.txt";

static struct site *site_for(uint64_t vaddr)
{
    size_t slot = (size_t)((vaddr >> 2) * 0x9E3779B97F4A7C15ull) & (capacity - 1);
    while (sites[slot].used && sites[slot].vaddr != vaddr) {
        slot = (slot + 1) & (capacity - 1);
    }
    return &sites[slot];
}

static void on_translate(qemu_plugin_id_t id, struct qemu_plugin_tb *tb)
{
    (void)id;
    for (size_t i = 0; i < qemu_plugin_tb_n_insns(tb); i++) {
        struct qemu_plugin_insn *insn = qemu_plugin_tb_get_insn(tb, i);
        struct site *site = site_for(qemu_plugin_insn_vaddr(insn));
        if (!site->used) {
            site->used = 1;
            site->vaddr = qemu_plugin_insn_vaddr(insn);
            size_t size = qemu_plugin_insn_size(insn);
            memcpy(&site->opcode, qemu_plugin_insn_data(insn), size < 4 ? size : 4);
        }
        qemu_plugin_register_vcpu_insn_exec_inline(insn, QEMU_PLUGIN_INLINE_ADD_U64, &site->count, 1);
    }
}

static void write_counts(qemu_plugin_id_t id, void *userdata)
{
    (void)id;
    (void)userdata;
    FILE *out = fopen(out_path, "w");
    if (!out) {
        perror(out_path);
        return;
    }
    for (size_t i = 0; i < capacity; i++) {
        if (sites[i].used && sites[i].count) {
            fprintf(out, "%llx %llu %08x\n", (unsigned long long)sites[i].vaddr,
                    (unsigned long long)sites[i].count, sites[i].opcode);
        }
    }
    fclose(out);
}

QEMU_PLUGIN_EXPORT int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t *info, int argc, char **argv)
{
    (void)info;
    for (int i = 0; i < argc; i++) {
        if (strncmp(argv[i], "out=", 4) == 0) {
            out_path = argv[i] + 4;
        }
    }
    sites = calloc(capacity, sizeof *sites);
    if (!sites) {
        return -1;
    }
    qemu_plugin_register_vcpu_tb_trans_cb(id, on_translate);
    qemu_plugin_register_atexit_cb(id, write_counts, NULL);
    return 0;
}
