/* The native cycle core's face to Python (drivers/native/__init__.py): the table of its boundary and
 * the extension module the import system finds it by. Built into the same library as
 * _cyclecore.c (setup.py); the only file of it that includes Python's headers.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include "_cyclecore.h"

/* --- the boundary: what drivers/native/__init__.py compares with drivers/native/_cyclecore.h ---------------- */
#define MC_ENTRY_(name, value) { #name, name },
static const struct mc_entry layout[] = {
    MC_CONSTANTS(MC_ENTRY_)
    MC_STATE_SLOTS(MC_ENTRY_)
    MC_AXIS_SLOTS(MC_ENTRY_)
    MC_RING_SLOTS(MC_ENTRY_)
    { NULL, 0 }
};

int64_t mc_abi_version(void) { return MC_ABI_VERSION; }

const struct mc_entry *mc_layout(void) { return layout; }

/* --- the extension module: `import drivers.native._cyclecore` finds this library by its name ------
 * drivers/native/__init__.py imports it for its path and loads the same library with ctypes (which
 * releases the GIL around mc_run); the module itself holds only the ABI version. */
static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "drivers.native._cyclecore",
    "The native cycle core (drivers/native/_cyclecore.c), called through ctypes by drivers.native.",
    -1, NULL, NULL, NULL, NULL, NULL
};

PyMODINIT_FUNC PyInit__cyclecore(void) {
    PyObject *m = PyModule_Create(&module);
    if (m != NULL && PyModule_AddIntConstant(m, "ABI_VERSION", MC_ABI_VERSION) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
