/*
 * The Python C API as a table of function pointers filled by dlsym at run time, so that
 * the wrapper links no libpython and loads in any host (see fmi2_wrapper.c).
 *
 * Python.h is included for types, prototypes and the PyConfig layout only. Never call a
 * Python function or macro directly: use PY(name)(...). Macros that touch Python data
 * (Py_None, Py_INCREF/Py_DECREF inline code, type checks) are off limits; Py_IncRef,
 * Py_DecRef and py.none are the replacements. -Wl,-z,defs turns any slip into a link error.
 */
#ifndef REGIONFORM_PYTHON_RUNTIME_H
#define REGIONFORM_PYTHON_RUNTIME_H

#include <Python.h>

#define STRINGIFY_(x) #x
#define STRINGIFY(x) STRINGIFY_(x)
#define BUILT_FOR_VERSION STRINGIFY(PY_MAJOR_VERSION) "." STRINGIFY(PY_MINOR_VERSION)

#define PYTHON_API(X)                                                                    \
    X(Py_IsInitialized) X(Py_GetVersion) X(PyGILState_Ensure) X(PyGILState_Release)      \
    X(PyEval_SaveThread) X(PyErr_Occurred) X(PyErr_Fetch) X(PyErr_NormalizeException)    \
    X(PyErr_Clear) X(Py_IncRef) X(Py_DecRef) X(PyObject_GetAttrString) X(PyObject_Call)  \
    X(PyObject_IsTrue) X(PyTuple_New) X(PyTuple_SetItem) X(PyList_New) X(PyList_SetItem) \
    X(PySequence_Size) X(PySequence_GetItem) X(PyFloat_FromDouble) X(PyFloat_AsDouble)   \
    X(PyLong_FromLong) X(PyLong_FromUnsignedLong) X(PyLong_AsLong) X(PyBool_FromLong)    \
    X(PyUnicode_FromString) X(PyUnicode_AsUTF8) X(PyBytes_FromStringAndSize)             \
    X(PyBytes_AsStringAndSize) X(PyModule_New) X(PyModule_GetDict) X(PyDict_SetItemString)\
    X(PyEval_GetBuiltins) X(Py_CompileStringExFlags) X(PyEval_EvalCode)                   \
    X(PyPreConfig_InitIsolatedConfig) X(Py_PreInitialize) X(PyConfig_InitIsolatedConfig) \
    X(PyConfig_SetBytesString) X(Py_InitializeFromConfig) X(PyConfig_Clear)              \
    X(PyStatus_Exception)

#define DECLARE_FIELD(name) __typeof__(name) *p_##name;
struct python_api { PYTHON_API(DECLARE_FIELD) PyObject *none; };
extern struct python_api py;
/* Token pasting keeps header macros of the same name from expanding. */
#define PY(name) (py.p_##name)

extern PyObject *bootstrap; /* module made from bootstrap.py, lives forever */

/* Start or find the interpreter once per process; 1 when usable. */
int ensure_python(const char *resources);
/* What ensure_python tried (libpython, PYTHONHOME, sys.path additions), for messages. */
const char *python_report_text(void);
/* How report lines that are fallbacks start (bootstrap.py marks its own the same way). */
#define WARNING_PREFIX "warning: "
/* The fallbacks among them (WARNING_PREFIX lines; "" when none), logged at instantiation. */
const char *python_warnings_text(void);

/* The helpers below need the GIL. */
PyObject *tuple_of(int n, ...);
PyObject *new_ref(PyObject *object);
PyObject *call_method(PyObject *object, const char *method, PyObject *args);
int take_exception(PyObject **one_line, PyObject **traceback);

#endif
